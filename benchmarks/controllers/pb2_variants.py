"""Which PB2 to ship: which slots mutate, and with which operators, around the GP's choice of learning rate.

Five controllers at the benchmark's settings, scored by its report against uniform SEARL (paired by seed):
``pbt`` (PBT's explore: each copy draws activation, architecture or hyperparameter, SEARL draws the argument),
``pb2`` (each copy takes the hyperparameter operator, PB2's GP choosing which rate and which factor),
``pb2-explore`` (PBT's explore whose hyperparameter copies take the GP's argument) and ``pb2-searl`` (uniform
SEARL: every slot draws one of the five operators, the hyperparameter ones taking the GP's argument). The choice
is made on the validation split (``--split validation``, the default), never on the test tasks.

    python benchmarks/controllers/pb2_variants.py --out /tmp/pb2-val --seeds 30

Not part of CI.
"""

from __future__ import annotations

import argparse

from validate_controllers import derived_spec, run_and_report, seed_range  # this script's folder is on the path

from autorl_gym import EXPLORE_OPERATORS, OPERATORS
from autorl_gym.app.benchmark import PB2Over


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True)
    parser.add_argument("--split", choices=("validation", "train"), default="validation")
    parser.add_argument("--first", type=int, default=0, help="the first seed")
    parser.add_argument("--seeds", type=int, default=30, help="how many seeds")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    # The spec of validate_controllers.py and operator_ablation.py for the validation split: uniform's runs shared.
    spec = derived_spec(args.split, seed_range(parser, args))
    candidates = {
        "pbt": "pbt",
        "pb2": "pb2",
        "pb2-explore": PB2Over(EXPLORE_OPERATORS),
        "pb2-searl": PB2Over(OPERATORS, every_slot=True),
    }
    print(run_and_report(candidates, args.out, spec, args.split, args.workers))


if __name__ == "__main__":
    main()
