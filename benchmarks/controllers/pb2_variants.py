"""Which PB2 to ship: which slots mutate, and with which operators, around the GP's choice of learning rate.

Five controllers at the benchmark's settings, scored by its report against uniform SEARL (paired by seed):
``pbt`` (PBT's explore: each copy draws activation, architecture or hyperparameter, SEARL draws the argument),
``pb2`` (each copy takes the hyperparameter operator, PB2's GP choosing which rate and which factor),
``pb2-explore`` (PBT's explore whose hyperparameter copies take the GP's argument) and ``pb2-searl`` (uniform
SEARL: every slot draws one of the five operators, the hyperparameter ones taking the GP's argument). The choice
is made on the validation split (``--split validation``, the default), never on the test tasks; ``--split test``
then runs the chosen variant at the benchmark's own spec (its tasks and seeds), so it shares a
``bench-controllers`` directory's runs.

    python benchmarks/controllers/pb2_variants.py --out /tmp/pb2-val --seeds 30
    python benchmarks/controllers/pb2_variants.py --out BENCH --split test --variants pb2-searl   # once chosen

Not part of CI.
"""

from __future__ import annotations

import argparse

from validate_controllers import derived_spec, run_and_report, seed_range  # this script's folder is on the path

from autorl_gym import EXPLORE_OPERATORS, OPERATORS
from autorl_gym.app.benchmark import BENCHMARK, PB2Over

VARIANTS = {
    "pbt": "pbt",
    "pb2": "pb2",
    "pb2-explore": PB2Over(EXPLORE_OPERATORS),
    "pb2-searl": PB2Over(OPERATORS, every_slot=True),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True)
    parser.add_argument("--split", choices=("validation", "train", "test"), default="validation")
    parser.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    parser.add_argument("--first", type=int, default=None, help="the first seed (default 0; not with --split test)")
    parser.add_argument("--seeds", type=int, default=None, help="how many seeds (default 30; not with --split test)")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    if args.split == "test":  # the benchmark itself, its own seeds
        if args.first is not None or args.seeds is not None:
            seeds = f"{BENCHMARK.seeds[0]}-{BENCHMARK.seeds[-1]}"
            parser.error(f"--split test runs the benchmark's seeds {seeds}: no --first or --seeds")
        spec = BENCHMARK
    else:  # the spec of validate_controllers.py and operator_ablation.py: uniform's runs shared
        args.first = 0 if args.first is None else args.first
        args.seeds = 30 if args.seeds is None else args.seeds
        spec = derived_spec(args.split, seed_range(parser, args))
    candidates = {name: VARIANTS[name] for name in args.variants}
    print(run_and_report(candidates, args.out, spec, args.split, args.workers))


if __name__ == "__main__":
    main()
