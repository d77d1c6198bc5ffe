"""A third party's algorithm, written and registered outside the package (``examples/custom_algorithm.py``: TD3 with
three critics), runs end to end: through ``SEARLEnv`` after a ``register_algorithm`` call, and through the CLI in a
fresh process that finds it as an installed package's entry point."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tiny import tiny

import autorl_gym
from autorl_gym import SEARLEnv, register_algorithm
from autorl_gym.config import SEARLConfig
from autorl_gym.registry import PLUGIN_GROUP, get_algorithm, registered

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
NAME, ENTRY_POINT = "td3_triple", "custom_algorithm:TripleCriticTD3"


@pytest.fixture
def plugin(monkeypatch):
    """The example's algorithm registered for one test, then forgotten (the registry is the process's)."""
    import autorl_gym.registry as registry

    monkeypatch.syspath_prepend(str(EXAMPLES))
    register_algorithm(NAME, ENTRY_POINT)
    yield get_algorithm(NAME)
    registry._ENTRY_POINTS.pop(NAME, None)
    get_algorithm.cache_clear()
    sys.modules.pop("custom_algorithm", None)


TINY = tiny(algorithm=NAME, population_size=2, budget=1500, min_train_steps=10, triple_batch_size=16)


def test_a_registered_algorithm_runs_through_searlenv(plugin):
    assert NAME in registered() and plugin.name == NAME and plugin.n_critics == 3
    env = SEARLEnv(**TINY)
    obs, info = env.reset(seed=0)
    agent = env.searl.population[0].agent
    assert sorted(agent.networks) == ["actor", "critic_1", "critic_2", "critic_3"]
    assert "td3_triple" in env.config.to_dict() and env.config.td3_triple.triple_batch_size == 16
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(np.array([4, 3]))  # hyperparameter, architecture
        done = terminated or truncated
    assert info["generation"] >= 1 and np.isfinite(info["best_fitness"])
    assert all(len(m.agent.critics) == 3 for m in env.searl.population)
    env.close()


def test_its_settings_are_a_section_of_the_config_with_its_own_checks(plugin):
    cfg = SEARLConfig.from_kwargs(**TINY)
    assert SEARLConfig.from_yaml(cfg.to_yaml()) == cfg
    with pytest.raises(ValueError, match="triple_batch_size=0"):
        SEARLConfig.from_kwargs(**{**TINY, "triple_batch_size": 0})
    with pytest.raises(ValueError, match="only 'sequential'|TD3_TRIPLE trains with 'sequential'"):
        SEARLEnv(**{**TINY, "trainer": "fused"}).reset(seed=0)


def test_a_bad_registration_is_one_clear_error():
    with pytest.raises(ValueError, match="invalid algorithm name 'Bad-Name'"):
        register_algorithm("Bad-Name", ENTRY_POINT)
    with pytest.raises(ValueError, match="must be 'module:Class'"):
        register_algorithm("fine_name", "no_colon")
    with pytest.raises(ValueError, match="already registered as 'autorl_gym.algorithms.td3:TD3'"):
        register_algorithm("td3", ENTRY_POINT)
    with pytest.raises(ValueError, match="must be one of"):
        get_algorithm("not_registered")


def test_an_installed_plugin_trains_through_the_cli(tmp_path, plugin):
    """A package's entry point (here a bare dist-info beside the example) makes the algorithm known to a fresh
    process: ``autorl-gym run --algorithm td3_triple`` trains it and its best agent loads here."""
    dist = tmp_path / "site" / "autorl_gym_triple-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: autorl-gym-triple\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[{PLUGIN_GROUP}]\n{NAME} = {ENTRY_POINT}\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path / "site"), str(EXAMPLES)])}
    out = tmp_path / "run"
    args = ["--task", "Pendulum-v1", "--algorithm", NAME, "--population-size", "2", "--hidden-sizes", "8"]
    args += ["--min-eval-steps", "50", "--budget", "1200", "--train-fraction", "0.05", "--min-train-steps", "10"]
    args += ["--triple-batch-size", "16", "--torch-threads", "1", "--verbosity", "quiet", "--test-episodes", "1"]
    done = subprocess.run(
        [sys.executable, "-m", "autorl_gym", "run", *args, "--out", str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    trained = autorl_gym.load_agent(out)
    assert trained.agent.KIND == NAME and len(trained.agent.critics) == 3
    action, _ = trained.predict(np.zeros(3, dtype=np.float32), deterministic=True)
    assert action.shape == (1,) and -2 <= action[0] <= 2
