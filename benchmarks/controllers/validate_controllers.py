"""Choose between learned controllers on the benchmark's validation tasks (never on its test tasks).

Each candidate (a saved controller's directory) and uniform SEARL run the validation tasks
(``autorl_gym.app.benchmark.BENCHMARK.validation_tasks``) at the benchmark's settings on seeds 0 .. ``--seeds`` - 1; the
report is the benchmark's (normalised scores, rliable IQM and CIs against uniform).

    python benchmarks/controllers/validate_controllers.py --out /tmp/validation --seeds 5 pbt mine=DIR_A other=DIR_B

Not part of CI.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence

from autorl_gym.app.benchmark import BENCHMARK, BenchmarkSpec, SavedController, benchmark


def parse_candidates(names: list[str]) -> dict:
    """``NAME=DIRECTORY`` (a saved controller) or a shipped controller's name, each to what the benchmark runs."""
    return {c.split("=", 1)[0]: (SavedController(c.split("=", 1)[1]) if "=" in c else c) for c in names}


def derived_spec(name: str, seeds: Sequence[int]) -> BenchmarkSpec:
    """The current benchmark's tasks and settings (its ``final`` on fresh episodes too) on ``seeds``, under version
    ``<version>-<name>``: such runs are never mixed with the reference's, nor with another script's."""
    return dataclasses.replace(BENCHMARK, version=f"{BENCHMARK.version}-{name}", seeds=tuple(seeds))


def seed_range(parser: argparse.ArgumentParser, args: argparse.Namespace) -> tuple[int, ...]:
    """Seeds ``args.first`` .. ``args.first + args.seeds - 1``; a negative first seed or no seeds is a usage error."""
    if args.first < 0 or args.seeds < 1:
        parser.error(f"--first {args.first} must be >= 0 and --seeds {args.seeds} >= 1")
    return tuple(range(args.first, args.first + args.seeds))


def run_and_report(candidates: dict, out: str, spec: BenchmarkSpec, split: str, workers: int) -> str:
    """Run uniform SEARL and ``candidates`` on ``split``'s tasks at ``spec`` (all on this machine: a derived spec
    has no packaged runs); the report against uniform, also written to ``out/report.md`` and ``report.json``."""
    report, _ = benchmark(candidates, out, spec, split, workers, use_reference=False, plots=False)
    return report.markdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "candidates", nargs="+", help="NAME=DIRECTORY of each saved controller, or a shipped controller's name"
    )
    parser.add_argument("--out", required=True)
    parser.add_argument("--seeds", type=int, default=5, help="seeds 0 .. N-1")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    # Seeds 0 .. N-1 of the validation task whatever the test split's seeds (the runs of controllers-v1's
    # validation, which used the same tasks, settings and seeds, stay comparable).
    spec = derived_spec("validation", range(args.seeds))
    print(run_and_report(parse_candidates(args.candidates), args.out, spec, "validation", args.workers))


if __name__ == "__main__":
    main()
