"""The application layer: whole runs, the ``autorl-gym`` command line and its plots.

It sits on top of the core (:mod:`autorl_gym`'s meta-environment and SEARL parts) and of
:mod:`agents` (the controllers); nothing in the core imports it (``tests/test_layout.py`` checks).

* :mod:`autorl_gym.app.runner` - a whole run: run directory, logs, checkpoints, resume, the best validated agent;
* :mod:`autorl_gym.app.cli` - the ``autorl-gym`` command (``python -m autorl_gym`` too);
* :mod:`autorl_gym.app.plots` - the figures of a run directory (needs the ``plot`` extra).
* :mod:`autorl_gym.app.benchmark` - the controller benchmark (``autorl-gym bench-controllers``; needs the ``bench``
  extra): versions, runs, statistics, figures and the packaged reference runs.
"""
