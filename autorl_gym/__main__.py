"""``python -m autorl_gym``: the ``autorl-gym`` command line (:mod:`autorl_gym.app.cli`)."""

import sys

from autorl_gym.app.cli import main

sys.exit(main())
