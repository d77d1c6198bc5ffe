"""Recheck a test-task result on seeds the benchmark never ran: controllers on the benchmark's test tasks with
seeds ``--first`` .. ``--first + --seeds - 1`` (default: the 30 seeds after the benchmark's last, 40-69 at
``controllers-v3``, whose seeds are 10-39).

The same settings and tasks as ``autorl-gym bench-controllers`` (the current version's: the final score on fresh
episodes), under a spec marked ``<version>-fresh-seeds``, so these runs are never mixed with the benchmark's.
Uniform SEARL runs here too: a score's baselines are made on the machine that computes it. A controller chosen on
the validation task and then found better than uniform on the benchmark's seeds should stay better here; this is
the check.

    python benchmarks/controllers/fresh_seeds.py --out /tmp/fresh learned   # the packaged learned controller
    python benchmarks/controllers/fresh_seeds.py --out /tmp/fresh --first 70 --seeds 10 pbt mine=DIR

Not part of CI.
"""

from __future__ import annotations

import argparse

from validate_controllers import (  # this script's folder is on the path
    derived_spec,
    parse_candidates,
    run_and_report,
    seed_range,
)

from autorl_gym.app.benchmark import BENCHMARK


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "candidates", nargs="+", help="a shipped controller's name, or NAME=DIRECTORY of a saved controller"
    )
    parser.add_argument("--out", required=True)
    parser.add_argument("--first", type=int, default=max(BENCHMARK.seeds) + 1, help="the first seed")
    parser.add_argument("--seeds", type=int, default=len(BENCHMARK.seeds), help="how many seeds")
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    seeds = seed_range(parser, args)
    spec = derived_spec("fresh-seeds", seeds)
    print(f"test tasks {', '.join(spec.test_tasks)}; seeds {seeds[0]}-{seeds[-1]}\n")
    print(run_and_report(parse_candidates(args.candidates), args.out, spec, "test", args.workers))


if __name__ == "__main__":
    main()
