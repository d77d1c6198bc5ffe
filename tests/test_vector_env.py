"""gym.make_vec("autorl_gym/SEARL-v0", num_envs=M): M runs in lockstep, each the run SEARLEnv gives alone."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import autorl_gym  # noqa: F401 - registers the env and its vector entry point
from autorl_gym import SEARLEnv
from autorl_gym.vector_env import SEARLVectorEnv

TINY = dict(task="Pendulum-v1", population_size=3, hidden_sizes=[8], min_eval_steps=50, budget=2400,
            train_fraction=0.05, min_train_steps=20, torch_threads=1)  # fmt: skip
EXACT = dict(trainer="sequential", evaluator="sequential")
SEEDS = [5, 6, 7]


def alone(seed: int, actions, **settings) -> list:
    env = SEARLEnv(**{**TINY, **settings})
    obs, _ = env.reset(seed=seed)
    steps = [(obs, 0.0, False)]
    for action in actions:
        obs, reward, terminated, _, info = env.step(action)
        steps.append((obs, reward, terminated, [r["fitness"] for r in info["records"]]))
        if terminated:
            break
    env.close()
    return steps


@pytest.mark.parametrize("settings, exact", [(EXACT, True), ({}, False)], ids=["reference", "default-backends"])
def test_run_i_is_the_run_searl_env_gives_alone(settings, exact):
    """Reference backends: the same observations, rewards and fitness exactly; the default (stacked or fused
    training, lockstep evaluation) stacks other members together: equal up to float rounding, tested to 1e-3
    relative on the fitness in the first generations (a rounding difference can change a later selection)."""
    venv = gym.make_vec("autorl_gym/SEARL-v0", num_envs=3, **TINY, **settings)
    assert isinstance(venv, SEARLVectorEnv) and venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    actions = np.random.default_rng(0).integers(0, 5, size=(2 if not exact else 4, 3, 3))
    obs, _ = venv.reset(seed=SEEDS)
    batched = [(obs, None, None)]
    for a in actions:
        obs, reward, terminated, truncated, info = venv.step(a)
        batched.append((obs, reward, terminated, info["records"]))
    for i, seed in enumerate(SEEDS):
        single = alone(seed, actions[:, i], **settings)
        for k, step in enumerate(single):
            for key, value in step[0].items():
                if exact:
                    np.testing.assert_array_equal(value, batched[k][0][key][i], err_msg=key)
                else:
                    np.testing.assert_allclose(value, batched[k][0][key][i], rtol=1e-3, atol=1e-3, err_msg=key)
            if k:
                fitness = [r["fitness"] for r in batched[k][3][i]]
                if exact:
                    assert step[1] == batched[k][1][i] and step[2] == batched[k][2][i] and step[3] == fitness
                else:
                    np.testing.assert_allclose(step[3], fitness, rtol=1e-3)
    venv.close()


def test_spaces_and_the_checks_that_apply_to_vector_envs():
    venv = SEARLVectorEnv(num_envs=2, **TINY, **EXACT)
    single = SEARLEnv(**TINY)
    assert venv.single_observation_space == single.observation_space
    assert venv.action_space.shape == (2, 3) and venv.single_action_space == single.action_space
    obs, info = venv.reset(seed=0)
    assert venv.observation_space.contains(obs) and info["generation"].shape == (2,)
    for _ in range(2):
        obs, reward, terminated, truncated, info = venv.step(venv.action_space.sample())
        assert venv.observation_space.contains(obs)
        assert reward.shape == terminated.shape == truncated.shape == (2,) and not truncated.any()
    with pytest.raises(ValueError, match=r"invalid actions of shape \[3\]: must be \(num_envs, population_size\)"):
        venv.step(np.zeros(3, dtype=np.int64))
    with pytest.raises(ValueError, match="invalid num_envs=0"):
        SEARLVectorEnv(num_envs=0, **TINY)
    venv.close()
    single.close()


def next_start(seed: int, **settings) -> tuple[dict, list]:
    """The start observation and records of a ``SEARLEnv`` reset with ``seed`` and then reset again without one (its
    next seed)."""
    env = SEARLEnv(**{**TINY, **settings})
    env.reset(seed=seed)
    obs, info = env.reset()
    env.close()
    return obs, info["records"]


def assert_run_is(obs, info, i: int, expected_obs: dict, expected_records: list) -> None:
    for key, value in expected_obs.items():
        np.testing.assert_array_equal(obs[key][i], value, err_msg=key)
    assert info["records"][i] == expected_records


def test_a_finished_run_restarts_on_the_next_step_with_its_next_seed():
    """The autoreset step starts run i as ``SEARLEnv`` reset with its seed and then again without one."""
    venv = SEARLVectorEnv(num_envs=2, **{**TINY, "budget": 1200}, **EXACT)
    first, _ = venv.reset(seed=[1, 2])
    terminated = np.zeros(2, dtype=bool)
    steps = 0
    while not terminated.all() and steps < 20:
        _, _, terminated, _, info = venv.step(np.zeros((2, 3), dtype=np.int64))
        steps += 1
    assert terminated.all()
    obs, reward, terminated, _, info = venv.step(np.zeros((2, 3), dtype=np.int64))  # the autoreset step
    assert (info["generation"] == 0).all() and (reward == 0).all() and not terminated.any()
    assert (obs["generation"] == 0).all()
    for i, seed in enumerate([1, 2]):
        assert_run_is(obs, info, i, *next_start(seed, budget=1200, **EXACT))
        assert not np.array_equal(obs["fitness"][i], first["fitness"][i])  # a new start, not the first one again
    venv.close()


def test_reset_mask_resets_the_masked_runs_and_keeps_the_others():
    """Gymnasium 1.x's partial reset: masked runs restart (with the seed given, or their next seed), the others keep
    their state and observation and go on as they would alone; ``info`` has the reset runs' entries."""
    venv = SEARLVectorEnv(num_envs=3, **TINY, **EXACT)
    venv.reset(seed=SEEDS)
    actions = np.random.default_rng(2).integers(0, 5, size=(2, 3, 3))
    stepped, *_ = venv.step(actions[0])
    options = {"reset_mask": np.array([True, False, True])}
    obs, info = venv.reset(seed=[11, None, None], options=options)
    assert list(options) == ["reset_mask"]  # the caller's options are left as they were
    assert info["_generation"].tolist() == [True, False, True] and info["generation"][[0, 2]].tolist() == [0, 0]
    start = SEARLEnv(**TINY, **EXACT)
    start_obs, start_info = start.reset(seed=11)
    start.close()
    assert_run_is(obs, info, 0, start_obs, start_info["records"])  # the seed given
    assert_run_is(obs, info, 2, *next_start(SEEDS[2], **EXACT))  # its next seed
    for key, value in stepped.items():
        np.testing.assert_array_equal(obs[key][1], value[1], err_msg=key)  # kept as it was
    obs, _, _, _, info = venv.step(actions[1])
    single = alone(SEEDS[1], actions[:, 1], **EXACT)
    for key, value in single[2][0].items():
        np.testing.assert_array_equal(obs[key][1], value, err_msg=key)  # its second generation, as alone
    assert [r["fitness"] for r in info["records"][1]] == single[2][3]
    venv.close()


@pytest.mark.parametrize(
    "mask, error, needle",
    [
        ([True, False], TypeError, r"\(a list\): must be a numpy bool array of shape \(2,\) with at least one True"),
        (np.array([1, 0]), TypeError, r"\(an array of dtype int64\): must be"),
        (np.array([True, False, True]), ValueError, r"reset_mask'\]=\[True, False, True\]: must be a numpy bool"),
        (np.zeros(2, dtype=bool), ValueError, r"reset_mask'\]=\[False, False\]: must be a numpy bool"),
    ],
    ids=["list", "dtype", "shape", "none-true"],
)
def test_a_bad_reset_mask_is_refused_with_one_error_before_anything_resets(mask, error, needle):
    venv = SEARLVectorEnv(num_envs=2, **TINY, **EXACT)
    with pytest.raises(ValueError, match=r"runs \[1\] were never reset"):
        venv.reset(options={"reset_mask": np.array([True, False])})
    obs, _ = venv.reset(seed=0)
    with pytest.raises(error, match=needle) as err:
        venv.reset(options={"reset_mask": mask})
    assert len(str(err.value).splitlines()) == 1
    for i, env in enumerate(venv.envs):
        for key, value in env.current_observation().items():
            np.testing.assert_array_equal(value, obs[key][i], err_msg=key)  # nothing was reset
    venv.close()


def test_runs_on_different_tasks_step_together_each_as_it_would_alone():
    """A task pool (or a reset to another task) gives the runs tasks of other observation and action shapes: their
    phases are grouped by task, and each run is still the one it would be alone."""
    pool = ["Pendulum-v1", "InvertedPendulum-v5"]
    venv = SEARLVectorEnv(num_envs=2, **{**TINY, "budget": 10**6})  # the default, stacking backends
    venv.reset(seed=SEEDS[:2])
    venv.envs[1].reset(seed=SEEDS[1], options={"task": pool[1]})
    assert [env.task for env in venv.envs] == pool
    actions = np.random.default_rng(1).integers(0, 5, size=(2, 2, 3))
    fitness = []
    for action in actions:
        _, _, _, _, info = venv.step(action)
        fitness.append([[r["fitness"] for r in info["records"][i]] for i in range(2)])
    venv.close()
    for i, task in enumerate(pool):
        single = alone(SEEDS[i], actions[:, i], budget=10**6, task=task)
        assert [step[3] for step in single[1:]] == [pytest.approx(f[i], rel=1e-3) for f in fitness], task


def test_the_ray_executor_is_refused_with_one_line():
    with pytest.raises(ValueError, match="invalid executor='ray' for a vector env"):
        SEARLVectorEnv(num_envs=2, **TINY, executor="ray")


class RaisesAtReset(gym.Wrapper):
    """Pendulum whose every reset raises: every member of a run on it fails, a generation spends nothing."""

    def reset(self, **kwargs):
        raise RuntimeError("the simulator is down")


gym.register("RaisesAtResetPendulum-v0", entry_point=lambda **kw: RaisesAtReset(gym.make("Pendulum-v1", **kw)))


def test_a_run_whose_every_task_raises_ends_alone_and_the_others_go_on():
    """Regression: a run whose every member failed at reset raised out of every ``step`` ("spent no
    interactions"), so the healthy runs never advanced while each failed step still trained them. Now that run
    ends alone (terminated, its error in ``info``, restarted on the next step) and the others are the runs they
    would be alone."""
    venv = SEARLVectorEnv(num_envs=2, **TINY, **EXACT)
    venv.reset(seed=SEEDS[:2])
    venv.envs[1].reset(seed=SEEDS[1], options={"task": "RaisesAtResetPendulum-v0"})
    actions = np.random.default_rng(3).integers(0, 5, size=(2, 2, 3))
    obs, reward, terminated, _, info = venv.step(actions[0])
    assert terminated.tolist() == [False, True] and reward[1] == 0.0
    assert info["_error"].tolist() == [False, True] and "spent no interactions" in info["error"][1]
    assert "the simulator is down" not in info["error"][1] and len(info["error"][1]) <= 303  # bounded
    assert info["records"][1] == []
    obs2, _, terminated2, _, info2 = venv.step(actions[1])  # run 1 restarts (its config's task), run 0 goes on
    assert not terminated2.any() and info2["generation"][1] == 0 and venv.envs[1].task == "Pendulum-v1"
    single = alone(SEEDS[0], actions[:, 0], **EXACT)
    for k, (step_obs, step_info) in enumerate([(obs, info), (obs2, info2)], start=1):
        for key, value in single[k][0].items():
            np.testing.assert_array_equal(step_obs[key][0], value, err_msg=key)
        assert [r["fitness"] for r in step_info["records"][0]] == single[k][3]
    venv.close()


def test_an_unreasonable_num_envs_is_refused_with_one_line_before_anything_is_built():
    """Regression: ``make_vec(num_envs=10**6)`` began building a million runs. Now at most ``MAX_NUM_ENVS`` (the
    cap on population_size) and all the runs' replays within this machine's memory, checked before any run."""
    from autorl_gym.replay import physical_memory, transition_bytes
    from autorl_gym.vector_env import MAX_NUM_ENVS

    with pytest.raises(ValueError, match=r"invalid num_envs=1000000: must be a positive integer, at most 1,000") as e:
        gym.make_vec("autorl_gym/SEARL-v0", num_envs=10**6, **TINY)
    assert len(str(e.value).splitlines()) == 1 and MAX_NUM_ENVS == 1000
    capacity = int(physical_memory() / (transition_bytes((3,), 1) * 100))  # one run's replay: 1 % of the memory
    with pytest.raises(ValueError, match=r"invalid num_envs=1000: 1000 runs' replays would take .* GiB for Pendulum"):
        SEARLVectorEnv(num_envs=1000, **{**TINY, "replay_capacity": capacity})
