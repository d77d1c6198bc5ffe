"""Package a controller benchmark's runs as the reference scores shipped with ``autorl_gym.app.benchmark``
(its ``data/``).

    autorl-gym bench-controllers --out bench --workers 2   # every shipped controller, at the current version
    python benchmarks/release/package_reference.py bench           # -> autorl_gym/app/benchmark/data/<version>.json

Only complete runs of a versioned spec (``autorl_gym.app.benchmark.BENCHMARKS``) by shipped controllers
(``agents.CONTROLLERS``; a benchmark factory's variant scored beside them is left out) are kept (every seed of every
test task per controller); floats are rounded as ``autorl_gym.app.benchmark.compact_run`` does (what the report prints
and more), so the file stays small, and a spot check on another machine compares its runs at that precision. A reference
holds on the machine that made it (and one whose CPU and library give the same numbers): elsewhere the spot check fails
and the baselines run there. The ``learned`` rows must come from the packaged controller (``--learned`` names
another one's directory), the ``ppo`` rows from the packaged PPO controller; the file records which, by the SHA-256
of their weights, and a test checks that they are the packaged ones.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
from pathlib import Path

from agents import CONTROLLERS, PACKAGED_LEARNED, PACKAGED_PPO
from agents.saved import WEIGHTS_FILE
from autorl_gym.app.benchmark import (
    BENCHMARKS,
    REFERENCE_DIR,
    SPEC_FILE,
    compact_run,
    read_runs,
    read_spec,
    score_matrix,
)


def _weights(directory: Path) -> dict[str, str]:
    """Which saved controller made a controller's rows: its directory's name and the SHA-256 of its weights."""
    return {"name": directory.name, "sha256": hashlib.sha256((directory / WEIGHTS_FILE).read_bytes()).hexdigest()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("bench", help="the output directory of autorl-gym bench-controllers")
    parser.add_argument("--out", default=str(REFERENCE_DIR))
    parser.add_argument("--learned", default=str(PACKAGED_LEARNED), help="the controller the learned rows ran")
    args = parser.parse_args()
    spec = read_spec(Path(args.bench) / SPEC_FILE)
    versioned = BENCHMARKS.get(spec.get("version"))
    if versioned is None or spec != versioned.as_dict():
        raise SystemExit(f"{args.bench} holds runs of another spec than those of {', '.join(BENCHMARKS)}")
    runs = read_runs(args.bench, versioned)
    others = sorted({r["controller"] for r in runs} - {"random", *CONTROLLERS})
    if others:  # variants scored beside them (benchmark factories): not what a name builds, so not a reference
        print(f"left out, not shipped controllers: {', '.join(others)}")
        runs = [r for r in runs if r["controller"] not in others]
    names = sorted({r["controller"] for r in runs} - {"random"})
    for name in names:  # every controller complete, or a clear error
        score_matrix(runs, name, versioned.test_tasks, versioned.seeds, "final")
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    data = {
        "spec": spec,
        "controllers": names,
        "made_with": [
            f"autorl-gym bench-controllers --benchmark {versioned.version} --out BENCH --workers 2",
            "python benchmarks/release/package_reference.py BENCH",
        ],
        "packaged_at_commit": commit,
        "learned": _weights(Path(args.learned)),
        **({"ppo": _weights(PACKAGED_PPO)} if "ppo" in names else {}),
        "runs": [compact_run(r) for r in runs],
    }
    path = Path(args.out) / f"{versioned.version}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, separators=(",", ":")) + "\n")
    print(f"{path}: {len(runs)} runs of {names}, {path.stat().st_size / 1024:.0f} KiB")


if __name__ == "__main__":
    main()
