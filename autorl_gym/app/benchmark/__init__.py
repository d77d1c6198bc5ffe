"""The controller benchmark: fixed tasks, settings and seeds; normalised scores; rliable aggregates.

A controller is scored by the SEARL runs it drives. Every run of the benchmark (one controller, one task, one
seed) is one meta-episode at :data:`BENCHMARK`'s settings: 4 members of [32] units, 20,000 interactions, about 20
generations. Its elite is validated every ``validate_every`` generations (and at the start and the end) on 10
noise-free episodes (:class:`~autorl_gym.elite.EliteValidator`, the validation ``autorl-gym run`` does; not
counted as interactions). Two numbers per run:

* ``final``: the return of the best validated agent (the one ``best_agent.pt`` would hold) on
  :attr:`BenchmarkSpec.final_episodes` fresh noise-free episodes after the run, whose seeds no validation drew
  (``controllers-v3`` on); ``controllers-v1`` and ``-v2`` keep their first definition, the best validated return
  itself (optimistic: the best of about 6 validations, scored on the episodes that chose it). Every run also
  records that value as ``best_validated``;
* ``anytime``: the mean, over the interactions from the first validation to the budget, of the best validated
  return so far: the area under the anytime curve divided by its width (sample efficiency).

Scores are normalised per task, ``(x - random) / (uniform - random)``: 0 is a uniform-random action policy's mean
return on the task (:func:`random_return`), 1 is the median of uniform SEARL's runs (the ``uniform`` controller)
on the same seeds. A task where uniform's median does not beat the random policy is named in the report and left
out of that metric's aggregate. Aggregates are rliable's interquartile mean with stratified bootstrap 95 %
confidence intervals (uniform's median resampled with the runs), the IQM difference to ``uniform`` (paired by
seed: a seed gives every controller the same start population) with its interval, and the share of seeds whose
run beats uniform's run of the same seed.

A run reproduces on one machine and library, not across CPUs: the kernels' float reductions follow the CPU's
vector width, and RL amplifies the last bits chaotically. So the baselines a score is normalised and paired by run
on the machine that computes it, unless a spot check of packaged runs reproduces them there exactly
(:func:`benchmark`; the report says which). ``autorl-gym bench-controllers`` runs it; a new controller is
scored with :func:`score`::

    from autorl_gym.app.benchmark import score

    report = score(MyController, workers=2)  # MyController(env, seed) -> a controller; the validation task
    print(report.markdown())

The package, one module per concern:

* :mod:`~autorl_gym.app.benchmark.spec` - what a version fixes (:class:`BenchmarkSpec`) and the versions;
* :mod:`~autorl_gym.app.benchmark.controllers` - controller factories (:class:`SavedController`,
  :class:`UniformOver`, :class:`PB2Over`, :func:`load_factory`);
* :mod:`~autorl_gym.app.benchmark.episode` - one run (:func:`run_one`) and a task's random-policy return;
* :mod:`~autorl_gym.app.benchmark.runs` - a benchmark directory's files (:func:`read_runs`);
* :mod:`~autorl_gym.app.benchmark.runner` - running the missing runs, in a process pool (:func:`run_benchmark`);
* :mod:`~autorl_gym.app.benchmark.reference` - the packaged reference runs (in ``data/``) and the spot check;
* :mod:`~autorl_gym.app.benchmark.stats` - normalised scores and rliable aggregates (:func:`aggregate`);
* :mod:`~autorl_gym.app.benchmark.figures` - the figures (:func:`plot_report`);
* :mod:`~autorl_gym.app.benchmark.scoring` - the one call: :func:`benchmark` and :func:`score`.
"""

from autorl_gym.app.benchmark.controllers import (
    ControllerFactory,
    PB2Over,
    SavedController,
    UniformOver,
    load_factory,
)
from autorl_gym.app.benchmark.episode import (
    FRESH_SEED_OFFSET,
    FreshEpisodeSeeds,
    anytime_score,
    final_return,
    random_return,
    run_one,
)
from autorl_gym.app.benchmark.figures import interval_figure, plot_report
from autorl_gym.app.benchmark.reference import (
    REFERENCE_DIR,
    REPRODUCED_FIELDS,
    compact_run,
    compare_run,
    reference_runs,
    spot_pairs,
)
from autorl_gym.app.benchmark.runner import run_benchmark, stop_on_interrupt
from autorl_gym.app.benchmark.runs import (
    REPORT_FILE,
    RUNS_FILE,
    SPEC_FILE,
    BenchmarkDirectoryError,
    read_runs,
    read_spec,
)
from autorl_gym.app.benchmark.scoring import benchmark, score
from autorl_gym.app.benchmark.spec import (
    BENCHMARK,
    BENCHMARK_V1,
    BENCHMARK_V2,
    BENCHMARKS,
    BenchmarkSpec,
    scope,
    spec_digest,
)
from autorl_gym.app.benchmark.stats import (
    METRICS,
    Report,
    aggregate,
    bootstrap_interval,
    normalise,
    paired_improvement,
    require_bench_extra,
    score_matrix,
)

__all__ = [
    "BENCHMARK",
    "BENCHMARKS",
    "BENCHMARK_V1",
    "BENCHMARK_V2",
    "FRESH_SEED_OFFSET",
    "METRICS",
    "REFERENCE_DIR",
    "REPORT_FILE",
    "REPRODUCED_FIELDS",
    "RUNS_FILE",
    "SPEC_FILE",
    "BenchmarkDirectoryError",
    "BenchmarkSpec",
    "ControllerFactory",
    "FreshEpisodeSeeds",
    "Report",
    "SavedController",
    "UniformOver",
    "PB2Over",
    "aggregate",
    "anytime_score",
    "benchmark",
    "bootstrap_interval",
    "compact_run",
    "compare_run",
    "final_return",
    "interval_figure",
    "load_factory",
    "normalise",
    "paired_improvement",
    "plot_report",
    "random_return",
    "read_runs",
    "read_spec",
    "reference_runs",
    "require_bench_extra",
    "run_benchmark",
    "run_one",
    "scope",
    "score",
    "score_matrix",
    "spec_digest",
    "spot_pairs",
    "stop_on_interrupt",
]
