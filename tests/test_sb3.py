"""Stable-Baselines3 on the vector env: the VecEnv adapter, PPO through it, and the controller of a trained policy."""

import json

import numpy as np
import pytest
import torch

from agents import make_controller
from autorl_gym import SEARLEnv, SEARLVectorEnv
from tests.tiny import stopped_and_resumed, tiny

sb3 = pytest.importorskip("stable_baselines3")

from agents import PACKAGED_PPO  # noqa: E402
from agents.sb3 import SB3Policy, make_sb3_vec_env, ppo_policy_kwargs  # noqa: E402

SETTINGS = tiny(population_size=3, budget=1500, argument_actions=True)


def test_the_adapter_flattens_rescales_and_resets_a_finished_run_in_the_same_step():
    vector = SEARLVectorEnv(2, **SETTINGS)
    venv = make_sb3_vec_env(vector)
    assert isinstance(venv, sb3.common.vec_env.VecEnv) and venv.action_space == vector.single_action_space
    venv.seed(5)
    first = venv.reset()
    single = SEARLEnv(**SETTINGS)
    obs, _ = single.reset(seed=5)  # run 0 of seed 5: the same start
    from gymnasium import spaces

    low, high = venv.low, venv.high
    flat = spaces.flatten(single.observation_space, obs)
    np.testing.assert_allclose(first[0], np.clip(2 * (flat - low) / (high - low) - 1, -1, 1), atol=1e-6)
    assert first.shape == (2, low.size) and np.all(np.abs(first) <= 1)
    ended = 0
    for _ in range(12):
        actions = np.tile(np.array([4, 1] * 3), (2, 1))
        out, rewards, dones, infos = venv.step(actions)
        assert out.shape == first.shape and rewards.shape == (2,) and dones.dtype == bool
        for i in np.flatnonzero(dones):
            ended += 1
            assert infos[i]["terminal_observation"].shape == (low.size,)
            assert infos[i]["task"] == "Pendulum-v1" and np.isfinite(infos[i]["best_fitness"])
            # the returned row is the next meta-episode's start, made in this step
            assert not np.array_equal(out[i], infos[i]["terminal_observation"])
            assert vector.envs[i].current_observation()["generation"][0] == 0
        if ended >= 2:
            break
    assert ended >= 2
    assert venv.get_attr("task") == ["Pendulum-v1", "Pendulum-v1"] and venv.env_is_wrapped(object) == [False, False]
    venv.close()
    single.close()


def test_ppo_learns_through_the_adapter_and_its_policy_saves_loads_and_acts_as_a_controller(tmp_path):
    venv = make_sb3_vec_env(SEARLVectorEnv(2, **SETTINGS))
    model = sb3.PPO("MlpPolicy", venv, n_steps=4, batch_size=8, n_epochs=2, gamma=1.0, seed=0, device="cpu",
                    policy_kwargs=ppo_policy_kwargs([16]))  # fmt: skip
    before = {k: v.clone() for k, v in model.policy.state_dict().items()}
    model.learn(8)
    assert any(not torch.equal(before[k], v) for k, v in model.policy.state_dict().items())
    env = SEARLEnv(**SETTINGS)
    controller = SB3Policy.from_model(model, env, [16], seed=0)
    assert controller.argument_actions
    controller.training = {"command": "x"}
    controller.save(tmp_path / "p")
    loaded = make_controller("learned", env, seed=0, learned=str(tmp_path / "p"))
    assert isinstance(loaded, SB3Policy) and loaded.training == {"command": "x"}
    obs, info = env.reset(seed=1)
    for mine, theirs in zip(loaded.logits(obs), controller.logits(obs)):
        torch.testing.assert_close(mine, theirs)
    actions = [loaded(obs, info) for _ in range(3)]
    assert all(env.action_space.contains(a) for a in actions)
    again = SB3Policy.load(tmp_path / "p", seed=0)
    np.testing.assert_array_equal([again(obs, info) for _ in range(3)], actions)  # seeded: the same draws
    greedy = SB3Policy.load(tmp_path / "p", greedy=True)
    expected = [int(t.argmax()) for t in controller.logits(obs)]
    assert greedy(obs, info).tolist() == expected
    env.step(actions[0])
    with pytest.raises(ValueError, match="needs argument_actions=True"):
        make_controller("learned", SEARLEnv(**{**SETTINGS, "argument_actions": False}), learned=str(tmp_path / "p"))
    with pytest.raises(ValueError, match="another population size"):
        make_controller("learned", SEARLEnv(**{**SETTINGS, "population_size": 4}), learned=str(tmp_path / "p"))
    venv.close()
    env.close()


def test_a_saved_sb3_policy_is_checked_before_anything_is_built(tmp_path):
    venv = make_sb3_vec_env(SEARLVectorEnv(1, **SETTINGS))
    model = sb3.PPO(
        "MlpPolicy", venv, n_steps=4, batch_size=4, seed=0, device="cpu", policy_kwargs=ppo_policy_kwargs([8])
    )
    env = SEARLEnv(**SETTINGS)
    SB3Policy.from_model(model, env, [8]).save(tmp_path / "p")
    meta = json.loads((tmp_path / "p" / "policy.json").read_text())
    for change, message in (
        ({"net_arch": [10**6]}, "out of bounds"),
        ({"net_arch": [16]}, "does not fit its policy.json"),
        ({"observation_space": {"fitness": {"shape": [2], "low": [0], "high": [1, 2]}}}, "finite bounds"),
        ({"greedy": "yes"}, "must be true or false"),
    ):
        (tmp_path / "p" / "policy.json").write_text(json.dumps({**meta, **change}))
        with pytest.raises(ValueError, match=message):
            SB3Policy.load(tmp_path / "p")
    torch.save({"evil": object()}, tmp_path / "p" / "policy.pt")
    (tmp_path / "p" / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="not a tensor-only file"):
        SB3Policy.load(tmp_path / "p")
    venv.close()
    env.close()


def benchmark_env(**overrides) -> SEARLEnv:
    """A meta-env of the benchmark's settings (TD3 populations of 4), the shape the packaged PPO was trained on."""
    from autorl_gym.app.benchmark import BENCHMARK

    return SEARLEnv(**{**BENCHMARK.settings, "task": "Pendulum-v1", "min_eval_steps": 20, **overrides})


def test_the_packaged_ppo_controller_names_arguments_and_refuses_an_env_it_was_not_trained_for():
    from agents import ARGUMENT_CONTROLLERS, CONTROLLERS, PACKAGED_PPO, load_ppo, needs_argument_actions

    assert "ppo" in CONTROLLERS and "ppo" in ARGUMENT_CONTROLLERS and needs_argument_actions("ppo")
    env = benchmark_env(argument_actions=True)
    obs, info = env.reset(seed=0)
    policy = make_controller("ppo", env, seed=4)
    assert isinstance(policy, SB3Policy) and policy.argument_actions and not policy.greedy
    saved = SB3Policy.load(PACKAGED_PPO, seed=4)
    for mine, theirs in zip(policy.logits(obs), saved.logits(obs)):
        torch.testing.assert_close(mine, theirs)
    draws = [policy(obs, info) for _ in range(3)]
    assert all(env.action_space.contains(a) for a in draws)
    np.testing.assert_array_equal([load_ppo(env, seed=4)(obs, info) for _ in range(1)], draws[:1])  # seeded
    env.step(draws[0])  # a slot's (operator, argument bin) pairs are actions the env takes
    assert policy.training["command"].startswith("python benchmarks/release/train_sb3_ppo.py")
    env.close()
    for build in (lambda e: make_controller("ppo", e), load_ppo):  # the same one line, by name or loaded
        with pytest.raises(
            ValueError, match="controller='ppo' chooses every operator's argument: .*--argument-actions"
        ):
            build(benchmark_env())
    fits = r"\(it acts on TD3 populations of 4, with argument actions\); train one for it \(.*train_sb3_ppo.py\)"
    with pytest.raises(ValueError, match=r"packaged ppo controller does not fit .*" + fits):
        make_controller("ppo", benchmark_env(argument_actions=True, population_size=3))
    with pytest.raises(ValueError, match="restricts the 'uniform', 'pbt' and 'pb2' controllers only, not 'ppo'"):
        make_controller("ppo", benchmark_env(argument_actions=True), operators=["noop"])


def test_a_ppo_run_through_the_cli_needs_argument_actions_and_then_runs(tmp_path):
    from click.testing import CliRunner

    from autorl_gym.app.cli import main

    args = ["run", "--task", "Pendulum-v1", "--population-size", "4", "--hidden-sizes", "32", "--budget", "1500"]
    args += ["--min-eval-steps", "50", "--train-fraction", "0.2", "--min-train-steps", "100", "--torch-threads", "1"]
    args += ["--test-episodes", "0", "--verbosity", "quiet", "--controller", "ppo"]
    refused = CliRunner().invoke(main, [*args, "--out", str(tmp_path / "no")])
    assert refused.exit_code != 0 and "--argument-actions" in refused.output and not (tmp_path / "no").exists()
    ran = CliRunner().invoke(main, [*args, "--argument-actions", "--out", str(tmp_path / "yes")])
    assert ran.exit_code == 0, ran.output
    lineage = [json.loads(line) for line in (tmp_path / "yes" / "lineage.jsonl").read_text().splitlines()]
    assert any(r["argument"].get("chosen") for r in lineage)  # the arguments the controller named were applied


def test_a_missing_extra_is_one_import_error_before_any_run(tmp_path, monkeypatch):
    import importlib.util

    from agents import require_controller_extra
    from autorl_gym.app.benchmark import benchmark

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "stable_baselines3" else real(name, *a)
    )
    with pytest.raises(ImportError, match=r"autorl-gym\[sb3\]"):
        require_controller_extra("ppo")
    require_controller_extra("learned")  # the packaged learned controller is a SlotPolicy: no SB3
    require_controller_extra("uniform")
    with pytest.raises(ImportError, match=r"autorl-gym\[sb3\]"):
        benchmark(["ppo"], tmp_path / "bench", plots=False, progress=False)
    assert not (tmp_path / "bench").exists()


def test_a_stopped_ppo_run_resumes_exactly(tmp_path):
    settings = dict(SETTINGS, population_size=4, budget=4000, seed=3, controller="ppo")
    resumed, straight = stopped_and_resumed(tmp_path, **settings)  # its generator's state is checkpointed too
    assert len(straight) >= 3 and resumed == straight


def test_a_controller_state_of_another_kind_is_refused():
    policy = SB3Policy.load(PACKAGED_PPO, seed=0)
    state = policy.state_dict()
    for bad in ({"generator": state["generator"][:-1]}, {"generator": [256] * len(state["generator"])}, {"rng": 1}):
        with pytest.raises(ValueError, match="not a SB3Policy's state: its generator state must be"):
            policy.load_state_dict(bad)
    other = SB3Policy.load(PACKAGED_PPO, seed=5)
    other.load_state_dict(state)
    assert other.generator.get_state().tolist() == policy.generator.get_state().tolist()
