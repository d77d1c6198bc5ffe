"""The executor seam: the serial executor is the in-process phases unchanged; the Ray executor gives the same run."""

import inspect
import logging
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from tiny import tiny

from autorl_gym.algorithms.td3 import make_trainer
from autorl_gym.app.run_directory import RunDirectory
from autorl_gym.config import RAY_MISSING, SEARLConfig
from autorl_gym.evaluation import make_task, rollout, rollout_lockstep
from autorl_gym.executors.ray_executor import MAX_SOCKET_PATH, RAY_TEMP_DIR, SOCKET_TAIL, ray_temp_dir
from autorl_gym.executors.serial import SerialExecutor
from autorl_gym.searl import SEARL

SMALL = tiny(population_size=4, trainer="sequential")


def assert_same(a, b, path="") -> None:
    """Exactly equal nested data (tensors, arrays, floats with nan, lists, dicts)."""
    if isinstance(a, torch.Tensor):
        assert torch.equal(a, b), path
    elif isinstance(a, np.ndarray):
        assert np.array_equal(a, b), path
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for key in a:
            assert_same(a[key], b[key], f"{path}.{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and np.isnan(a):
        assert np.isnan(b), path
    else:
        assert a == b, (path, a, b)


def assert_close(a, b, path="", tol=1e-3) -> None:
    """Nested data equal up to float rounding grown over a short run: floats, tensors and float arrays within
    ``tol`` (relative and absolute); integers, strings, flags and the structure exactly."""
    if isinstance(a, torch.Tensor):
        assert a.shape == b.shape and a.dtype == b.dtype, path
        assert torch.allclose(a.double(), b.double(), rtol=tol, atol=tol, equal_nan=True), path
    elif isinstance(a, np.ndarray) and a.dtype.kind == "f":
        assert a.shape == b.shape, path
        assert np.allclose(a, b, rtol=tol, atol=tol, equal_nan=True), path
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for key in a:
            assert_close(a[key], b[key], f"{path}.{key}", tol)
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_close(x, y, f"{path}[{i}]", tol)
    elif isinstance(a, float):
        assert (np.isnan(a) and np.isnan(b)) or abs(a - b) <= tol * max(1.0, abs(a)), (path, a, b)
    elif hasattr(a, "__dataclass_fields__"):
        assert_close(vars(a), vars(b), path, tol)
    else:
        assert_same(a, b, path)


def assert_same_rollouts(got, expected) -> None:
    assert len(got) == len(expected)
    for g, e in zip(got, expected):
        assert g.returns == e.returns and g.steps == e.steps and g.error == e.error
        assert_same(g.transitions, e.transitions)


def run(generations: int = 2, on_start=None, **kwargs) -> dict:
    """A fixed-seed run: its records, selections, frames and final state (population, RNGs, replay)."""
    searl = SEARL(SEARLConfig.from_kwargs(**{**SMALL, **kwargs}), seed=3)
    try:
        if on_start is not None:
            on_start(searl)
        results = [searl.start()]
        codes = np.random.default_rng(1)
        for _ in range(generations):
            results.append(searl.generation(codes.integers(0, 5, size=searl.cfg.population.population_size)))
        return {
            "records": [r.records for r in results],
            "selected": [r.selected for r in results],
            "frames": [r.frames for r in results],
            "state": searl.state(),
        }
    finally:
        searl.close()


# ------------------------------------------------------------------ serial
@pytest.mark.parametrize("evaluator", ["lockstep", "sequential"])
def test_serial_evaluate_is_the_direct_rollouts(evaluator):
    """SEARL.evaluate through the serial executor = today's rollout_lockstep (TD3, lockstep) or member-by-member
    rollouts with the same per-member seeds: same fitness, same transitions in the replay."""
    searl = SEARL(SEARLConfig.from_kwargs(**SMALL, evaluator=evaluator), seed=5)
    try:
        assert isinstance(searl.executor, SerialExecutor)
        agents = [m.agent.clone() for m in searl.population]
        rng = np.random.default_rng()
        rng.bit_generator.state = searl.eval_rng.bit_generator.state
        frames = searl.evaluate()
    finally:
        searl.close()
    seeds = rng.integers(2**63 - 1, size=len(agents))
    rngs = [np.random.default_rng(int(s)) for s in seeds]
    envs = [make_task("Pendulum-v1") for _ in agents]
    if evaluator == "lockstep":
        expected = rollout_lockstep(agents, envs, rngs, 50, 0.1)
    else:
        expected = [rollout(a, e, r, 50, 0.1) for a, e, r in zip(agents, envs, rngs)]
    assert [m.fitness for m in searl.population] == [r.fitness for r in expected]
    assert frames == sum(r.steps for r in expected)
    obs = np.concatenate([r.transitions["obs"] for r in expected])
    assert np.array_equal(searl.replay.obs[: len(obs)], obs) and len(searl.replay) == len(obs)


def test_serial_dqn_evaluates_member_by_member():
    """DQN members act one by one (noisy layers), whatever the evaluator: the executor's rollouts are rollout's."""
    kwargs = dict(task="CartPole-v1", population_size=2, hidden_sizes=[8], min_eval_steps=30, atoms=11)
    cfg = SEARLConfig.from_kwargs(**kwargs)
    searl = SEARL(cfg, seed=2)
    try:
        agents = [m.agent for m in searl.population]
        clones = [a.clone() for a in agents]
        got = searl.executor.evaluate([0, 1], agents, [11, 12], 30, 0.05, False)
    finally:
        searl.close()
    envs = [make_task("CartPole-v1") for _ in clones]
    expected = [rollout(a, e, np.random.default_rng(s), 30, 0.05) for a, e, s in zip(clones, envs, [11, 12])]
    assert_same_rollouts(got, expected)


def test_serial_train_is_the_trainer():
    """SEARL.train through the serial executor = the trainer backend called directly with the same seeds."""
    searl = SEARL(SEARLConfig.from_kwargs(**SMALL), seed=7)
    try:
        searl.start()
        agents = [m.agent.clone() for m in searl.population]
        rng = np.random.default_rng()
        rng.bit_generator.state = searl.train_rng.bit_generator.state
        stats = searl.train(20)
        seeds = [int(s) for s in rng.integers(2**62, size=len(agents))]
        expected = make_trainer("sequential", searl.cfg.td3).train(agents, searl.replay, 20, seeds)
        assert [s.value_loss for s in stats] == [s.value_loss for s in expected]
        for member, agent in zip(searl.population, agents):
            assert_same(member.agent.state()["weights"], agent.state()["weights"])
    finally:
        searl.close()


def test_serial_replaces_a_task_that_raised():
    import gymnasium as gym

    class BrokenReset(gym.Wrapper):
        def reset(self, **kwargs):
            raise RuntimeError("broken task")

    executor = SerialExecutor("Pendulum-v1", 2, trainer=None, lockstep=False)
    executor.envs[1] = BrokenReset(executor.envs[1])
    results = executor.evaluate([0, 1], [None, None], [1, 2], 10, 0.1, random_actions=True)
    assert results[0].error is None and results[1].error == "RuntimeError: broken task"
    assert not isinstance(executor.envs[1], BrokenReset)  # a fresh copy of the task
    executor.close()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(executor="threads"), "invalid executor='threads': must be one of"),
        (dict(num_workers=0), "invalid num_workers=0"),
        (dict(ray_address=""), "invalid ray_address=''"),
        (dict(executor="ray", device="cuda"), "invalid device='cuda': must be 'cpu' with executor='ray'"),
    ],
)
def test_bad_executor_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SEARLConfig.from_kwargs(**SMALL, **kwargs).validate()


def test_ray_missing_is_one_clear_error(monkeypatch):
    import importlib.util

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else find_spec(name, *a))
    with pytest.raises(ValueError, match="needs ray: pip install 'autorl-gym\\[ray\\]'"):
        SEARLConfig.from_kwargs(**SMALL, executor="ray").validate()
    assert "pip install 'autorl-gym[ray]'" in RAY_MISSING


# --------------------------------------------------------------------- ray
@pytest.fixture
def ray_down():
    """Ray is shut down after the test, whatever happened."""
    ray = pytest.importorskip("ray")
    yield ray
    if ray.is_initialized():
        ray.shutdown()


# Bit for bit needs the sequential evaluator too: the lockstep one stacks each worker's actors (2 here, not 4),
# which changes float rounding in the stacked forward pass.
RAY_EXACT = dict(evaluator="sequential")


@pytest.fixture(scope="module")
def serial_result():
    return run(**RAY_EXACT)


@pytest.mark.ray
@pytest.mark.timeout(300)
def test_ray_keeps_the_learners_as_the_serial_run(ray_down):
    """reset_learner=False: the workers train on the members' kept targets and Adam moments and send them back,
    so the run (its checkpointable state, learners included) equals the serial one."""
    serial = run(reset_learner=False, **RAY_EXACT)
    assert any(m["agent"]["learner"] is not None for m in serial["state"]["population"])
    assert_same(run(executor="ray", num_workers=2, reset_learner=False, **RAY_EXACT), serial)


@pytest.mark.ray
@pytest.mark.timeout(300)
def test_ray_gives_the_serial_result(ray_down, serial_result):
    """2 workers, 4 members, 2 generations: the same records, selections and final weights, RNGs and replay."""
    assert_same(run(executor="ray", num_workers=2, **RAY_EXACT), serial_result)
    assert not ray_down.is_initialized()  # the run's own Ray instance stopped with the run


@pytest.mark.ray
@pytest.mark.timeout(300)
def test_ray_with_the_default_backends_matches_serial_within_float_tolerance(ray_down):
    """The default trainer (fused, or stacked without a compiler) and the lockstep evaluator stack each worker's
    members only, so the run differs from the serial one by float rounding: the same selections and operators,
    fitness and weights within 1e-3 after 2 generations."""
    defaults = dict(trainer="auto", evaluator="lockstep")
    serial = run(**defaults)
    ray_run = run(executor="ray", num_workers=2, **defaults)
    assert ray_run["selected"] == serial["selected"]
    assert_close(ray_run, serial)


@pytest.mark.ray
@pytest.mark.timeout(300)
def test_ray_worker_killed_mid_phase_gives_the_same_result(ray_down, serial_result, caplog):
    """A worker killed right after a phase's calls went out (once in an evaluation, once in a training phase)
    is replaced, its slots re-run from the driver's copies: the run is unchanged."""
    killed = []

    def kill_once_per_phase(phase, actors):
        if phase not in killed:
            killed.append(phase)
            ray_down.kill(actors[-1])

    def install(searl):
        searl.executor.on_phase_submitted = kill_once_per_phase

    with caplog.at_level(logging.WARNING, logger="autorl_gym.executors.ray_executor"):
        result = run(executor="ray", num_workers=2, on_start=install, **RAY_EXACT)
    assert killed == ["evaluate", "train"]
    assert_same(result, serial_result)
    warnings = [r.getMessage() for r in caplog.records if "died during" in r.getMessage()]
    assert len(warnings) == 2, warnings


@pytest.mark.ray
@pytest.mark.timeout(300)
def test_a_checkpoint_written_under_ray_resumes_serially_and_the_other_way_round(ray_down, tmp_path):
    from autorl_gym import SEARLEnv

    settings = {**SMALL, **RAY_EXACT, "budget": 50_000}
    actions = np.random.default_rng(0).integers(0, 5, size=(2, 4))
    straight = SEARLEnv(**settings)
    straight.reset(seed=2)
    for a in actions:
        straight.step(a)
    expected = straight.searl.state()
    straight.close()
    for first, then in (("ray", "serial"), ("serial", "ray")):
        env = SEARLEnv(**settings, executor=first, num_workers=2)
        env.reset(seed=2)
        env.step(actions[0])
        path = env.save(tmp_path / f"{first}.pt")
        env.close()
        resumed = SEARLEnv.load(path, executor=then)
        assert resumed.config.run.executor == then
        resumed.step(actions[1])
        assert_same(resumed.searl.state(), expected)
        resumed.close()


# --------------------------------------------------- ray: where its files go
@pytest.fixture
def short_dir():
    """A new directory with a short path (Ray's Unix socket paths must fit in 107 bytes; pytest's tmp_path is
    longer), removed after the test."""
    path = Path(tempfile.mkdtemp(prefix="arl-", dir="/tmp" if os.path.isdir("/tmp") else None))
    assert len(os.fsencode(path / "run" / RAY_TEMP_DIR)) <= MAX_SOCKET_PATH - SOCKET_TAIL
    yield path
    shutil.rmtree(path, ignore_errors=True)


def test_a_ray_folder_does_not_make_a_run_directory_foreign(tmp_path):
    (tmp_path / RAY_TEMP_DIR / "session_latest").mkdir(parents=True)  # what a killed ray run leaves
    (tmp_path / ".lock").touch()
    assert RunDirectory(tmp_path).foreign_files() == []
    (tmp_path / ".cache").mkdir()  # other hidden entries are still someone else's
    assert RunDirectory(tmp_path).foreign_files() == [".cache"]


def test_ray_temp_dir_is_in_the_run_directory_or_a_short_temporary_one(short_dir, tmp_path, caplog):
    plain, made = ray_temp_dir(None)
    os.rmdir(plain)
    assert plain.startswith(os.path.join(tempfile.gettempdir(), "autorl-ray-")) and not made
    out = short_dir / "run"
    (out / RAY_TEMP_DIR / "session_old").mkdir(parents=True)  # a killed run's leftovers are cleared
    assert ray_temp_dir(str(out)) == (str(out / RAY_TEMP_DIR), False)
    assert list((out / RAY_TEMP_DIR).iterdir()) == []
    assert ray_temp_dir(str(short_dir / "new")) == (str(short_dir / "new" / RAY_TEMP_DIR), True)  # made for it
    long_out = tmp_path / ("x" * (MAX_SOCKET_PATH - SOCKET_TAIL))
    with caplog.at_level(logging.INFO, logger="autorl_gym.executors.ray_executor"):
        path, made = ray_temp_dir(str(long_out))
    try:
        assert Path(path).name.startswith("autorl-ray-") and Path(path).is_dir() and not made
        assert not long_out.exists()
        lines = [r.getMessage() for r in caplog.records]
        assert len(lines) == 1 and path in lines[0] and f"within {MAX_SOCKET_PATH} bytes" in lines[0], lines
    finally:
        os.rmdir(path)


@pytest.mark.ray
@pytest.mark.timeout(300)
def test_ray_keeps_its_files_in_the_run_directory_and_removes_them_on_close(ray_down, short_dir, serial_result):
    """With a run directory, the run's Ray instance lives in OUT/.ray (which is not foreign there) while the run
    runs; closing the run leaves nothing behind (not even OUT where the run made it), and the result is unchanged."""
    seen = {}

    def look(searl):
        out = Path(searl.cfg.experiment.out)
        seen["temp_dir"] = searl.executor.temp_dir
        seen["sockets"] = sorted(p.name for p in (out / RAY_TEMP_DIR).glob("session_*/sockets/*"))
        seen["foreign"] = RunDirectory(out).foreign_files()

    existing = short_dir / "run"
    existing.mkdir()
    result = run(on_start=look, executor="ray", num_workers=2, out=str(existing), **RAY_EXACT)
    assert seen["temp_dir"] == str(existing / RAY_TEMP_DIR)
    assert {"plasma_store", "raylet"} <= set(seen["sockets"]) and seen["foreign"] == []
    assert list(existing.iterdir()) == [] and not ray_down.is_initialized()
    assert_same(result, serial_result)
    new = short_dir / "new"
    run(generations=0, on_start=look, executor="ray", num_workers=2, out=str(new), **RAY_EXACT)
    assert seen["temp_dir"] == str(new / RAY_TEMP_DIR) and not new.exists()


# ------------------------------------------------------ ray: a two-node cluster
@pytest.mark.ray
@pytest.mark.timeout(300)
def test_ray_on_a_two_node_cluster_gives_the_serial_result(ray_down, serial_result, monkeypatch):
    """A simulated cluster of two 1-CPU nodes (one worker each: a worker takes one CPU), joined by address: the
    same result as the serial run. The cluster is shut down whatever happens.

    Hermetic: ``Cluster`` writes its address to ``ray_current_cluster`` in Ray's default temporary folder
    (``$RAY_TMPDIR/ray``, else ``$TMPDIR/ray`` or ``/tmp/ray``) without creating that folder, so a machine where
    no earlier Ray run left it failed here. The test points ``RAY_TMPDIR`` at a folder of its own (made, then
    removed), so nothing outside it is read or left behind."""
    from ray.cluster_utils import Cluster

    temp = tempfile.mkdtemp(prefix="arl-cluster-", dir="/tmp" if os.path.isdir("/tmp") else None)
    monkeypatch.setenv("RAY_TMPDIR", temp)
    os.makedirs(os.path.join(temp, "ray"))  # Ray's default temporary folder under RAY_TMPDIR
    # no auth token written to ~/.ray where this Ray would make one for a test cluster
    no_token = {"enable_token_auth": False} if "enable_token_auth" in inspect.signature(Cluster).parameters else {}
    cluster = None
    try:
        cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "temp_dir": temp}, **no_token)
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        nodes = []

        def look(searl):
            nodes.extend(n for n in ray_down.nodes() if n["Alive"])

        result = run(on_start=look, executor="ray", num_workers=2, ray_address=cluster.address, **RAY_EXACT)
        assert len(nodes) == 2 and all(n["Resources"]["CPU"] == 1 for n in nodes)
        assert_same(result, serial_result)
        assert not ray_down.is_initialized()  # the driver left the cluster; the cluster is not its to stop
    finally:
        if ray_down.is_initialized():
            ray_down.shutdown()
        if cluster is not None:
            cluster.shutdown()
        shutil.rmtree(temp, ignore_errors=True)


def test_an_unreachable_ray_address_is_one_clear_error():
    from autorl_gym.executors.ray_executor import check_reachable

    with pytest.raises(ValueError, match=r"cannot reach the Ray cluster at ray_address='127.0.0.1:1'"):
        check_reachable("127.0.0.1:1", timeout=2)
    with pytest.raises(ValueError, match="cannot reach"):
        check_reachable("ray://127.0.0.1:1", timeout=2)
    check_reachable("auto")  # left to Ray


@pytest.mark.ray
@pytest.mark.timeout(300)
def test_ray_trains_a_subset_of_the_slots_as_the_serial_executor(ray_down):
    """A member with an empty own replay skips the phase (SEARL.train passes the others' slots): on Ray the other
    members train exactly as serially."""

    def trained(executor: str):
        cfg = SEARLConfig.from_kwargs(**{**SMALL, **RAY_EXACT}, shared_replay=False, executor=executor, num_workers=2)
        searl = SEARL(cfg, seed=3)
        try:
            searl.start()
            searl.replays[2] = searl.replays[2].__class__(cfg.run.replay_capacity, (3,), (1,))  # nothing to learn
            stats = searl.train(30)
            return [m.agent.state()["weights"] for m in searl.population], [s.steps for s in stats]
        finally:
            searl.close()

    serial_weights, serial_steps = trained("serial")
    ray_weights, ray_steps = trained("ray")
    assert serial_steps == ray_steps and serial_steps[2] == 0 and all(s > 0 for i, s in enumerate(ray_steps) if i != 2)
    assert_same(ray_weights, serial_weights)
