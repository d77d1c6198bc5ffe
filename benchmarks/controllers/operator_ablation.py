"""Which operators matter: uniform SEARL against uniform SEARL without one operator, at the benchmark's settings.

Each ablation ``without-<operator>`` draws every slot's operator uniformly from the other four
(``autorl_gym.app.benchmark.UniformOver``); the report is the benchmark's (normalised scores, rliable IQM and CIs of the
difference to uniform, paired by seed). A stateless controller can do no better than the best fixed mixture of
operators; the ablations probe how far from uniform that mixture lies: one far above uniform shows a controller
something to learn.

    python benchmarks/controllers/operator_ablation.py --out /tmp/ablation --split validation --seeds 30

Seeds ``--first`` .. ``--first + --seeds - 1`` (default 0 ..). ``--split test`` is an analysis only, never a way
to choose a controller: with every ablation on the test tasks it measures how much a controller that knew each
task's best ablation would gain. Not part of CI.
"""

from __future__ import annotations

import argparse

from validate_controllers import derived_spec, run_and_report, seed_range  # this script's folder is on the path

from autorl_gym import OPERATORS
from autorl_gym.app.benchmark import UniformOver


def ablations(removed: list[str]) -> dict[str, UniformOver]:
    """``{"without-<op>": UniformOver(the other operators)}`` for each operator in ``removed``."""
    return {f"without-{op}": UniformOver(tuple(o for o in OPERATORS if o != op)) for op in removed}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True)
    parser.add_argument("--split", choices=("validation", "train", "test"), default="validation")
    parser.add_argument("--first", type=int, default=0, help="the first seed")
    parser.add_argument("--seeds", type=int, default=30, help="how many seeds")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--remove", nargs="+", choices=OPERATORS, default=list(OPERATORS), help="one ablation each")
    args = parser.parse_args()
    # The same spec as validate_controllers.py for the validation split, so its uniform runs are shared.
    spec = derived_spec(args.split, seed_range(parser, args))
    print(run_and_report(ablations(args.remove), args.out, spec, args.split, args.workers))


if __name__ == "__main__":
    main()
