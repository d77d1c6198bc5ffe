"""Reliability: exact resume, kill -9 and resume, divergence, broken tasks, bad input, safe loading."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from tiny import progress_rows, tiny

import autorl_gym
from autorl_gym import SEARLEnv
from autorl_gym.app.run_directory import RunLinkError, _append
from autorl_gym.app.runner import RunDirectory, load_best_agent, load_latest, run_experiment
from autorl_gym.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from autorl_gym.config import SEARLConfig

TINY = tiny(population_size=3, budget=50_000)
ACTIONS = np.random.default_rng(0).integers(0, 5, size=(5, 3))


def weights(env: SEARLEnv) -> list[torch.Tensor]:
    return [
        p.detach().clone()
        for m in env.unwrapped.searl.population
        for net in m.agent.networks.values()
        for p in net.parameters()
    ]


# --------------------------------------------------------------------- resume
def test_exact_resume_in_a_fresh_process(tmp_path):
    straight = SEARLEnv(**TINY)
    straight.reset(seed=7)
    steps = [straight.step(a) for a in ACTIONS]

    partial = SEARLEnv(**TINY)
    partial.reset(seed=7)
    for a in ACTIONS[:2]:
        partial.step(a)
    ckpt = partial.save(tmp_path / "run.pt")

    script = textwrap.dedent(
        f"""
        import json, sys, numpy as np, torch
        torch.set_num_threads(1)  # as this process (conftest): same seed + same threads = same numbers
        from autorl_gym import SEARLEnv
        env = SEARLEnv.load({str(ckpt)!r})
        out = []
        for a in {ACTIONS[2:].tolist()!r}:
            obs, reward, term, trunc, info = env.step(np.array(a))
            out.append({{"obs": {{k: v.tolist() for k, v in obs.items()}}, "reward": reward, "info": info}})
        env.save({str(tmp_path / "final.pt")!r})
        json.dump(out, open({str(tmp_path / "steps.json")!r}, "w"))
        """
    )
    subprocess.run([sys.executable, "-c", script], check=True, timeout=240)
    resumed = json.loads((tmp_path / "steps.json").read_text())
    for (obs, reward, _, _, info), other in zip(steps[2:], resumed):
        assert reward == other["reward"]
        for key, value in obs.items():
            np.testing.assert_array_equal(value, np.asarray(other["obs"][key], dtype=np.float32))
        assert info["interactions"] == other["info"]["interactions"]
        assert [r["fitness"] for r in info["records"]] == [r["fitness"] for r in other["info"]["records"]]
    final = SEARLEnv.load(tmp_path / "final.pt")
    for a, b in zip(weights(straight), weights(final)):
        assert torch.equal(a, b)


def test_resume_keeps_replay_and_rngs(tmp_path):
    env = SEARLEnv(**TINY)
    env.reset(seed=3)
    env.step(ACTIONS[0])
    path = env.save(tmp_path / "c.pt")
    loaded = SEARLEnv.load(path)
    assert len(loaded.searl.replay) == len(env.searl.replay)
    np.testing.assert_array_equal(
        loaded.searl.replay.obs[: len(env.searl.replay)], env.searl.replay.obs[: len(env.searl.replay)]
    )
    assert loaded.searl.select_rng.bit_generator.state == env.searl.select_rng.bit_generator.state
    assert loaded.np_random.bit_generator.state == env.np_random.bit_generator.state
    # The hyperparameters come back too (the complaint about Ray's PBT restore).
    env.searl.population[1].agent.actor_lr = 2.5e-4
    loaded = SEARLEnv.load(env.save(tmp_path / "d.pt"))
    assert loaded.searl.population[1].agent.actor_lr == 2.5e-4
    assert [m.id for m in loaded.searl.population] == [m.id for m in env.searl.population]


def test_resume_without_replay_is_smaller(tmp_path):
    env = SEARLEnv(**TINY)
    env.reset(seed=3)
    with_replay = env.save(tmp_path / "a.pt")
    without = env.save(tmp_path / "b.pt", include_replay=False)
    assert without.stat().st_size < with_replay.stat().st_size
    assert len(SEARLEnv.load(without).searl.replay) == 0


# ---------------------------------------------------------------- kill -9
CLI_ARGS = [
    "--task",
    "Pendulum-v1",
    "--population-size",
    "2",
    "--budget",
    "2800",
    "--min-eval-steps",
    "50",
    "--hidden-sizes",
    "8",
    "--min-train-steps",
    "150",
    "--torch-threads",
    "1",
    "--verbosity",
    "quiet",
    "--seed",
    "5",
]


def cli(*args: str, timeout: float = 300, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "autorl_gym", *args], capture_output=True, text=True, timeout=timeout, **kwargs
    )


def test_kill_9_mid_generation_then_resume_gives_the_same_run(tmp_path):
    reference = tmp_path / "reference"
    done = cli("run", *CLI_ARGS, "--out", str(reference))
    assert done.returncode == 0, done.stderr

    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "autorl_gym", "run", *CLI_ARGS, "--out", str(killed)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 240
    while time.time() < deadline:  # wait for two finished generations, then kill during the next one
        if (killed / "progress.csv").exists() and len(progress_rows(killed)) >= 3:
            break
        if proc.poll() is not None:
            pytest.fail("the run ended before it could be killed")
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    rows_at_kill = len(progress_rows(killed))
    assert rows_at_kill < len(progress_rows(reference))

    resumed = cli("resume", str(killed))
    assert resumed.returncode == 0, resumed.stderr
    assert progress_rows(killed) == progress_rows(reference)
    lineage = lambda d: [json.loads(line) for line in open(d / "lineage.jsonl")]  # noqa: E731
    assert lineage(killed) == lineage(reference)
    a, _ = load_latest(RunDirectory(reference))
    b, _ = load_latest(RunDirectory(killed))
    for x, y in zip(weights(a), weights(b)):
        assert torch.equal(x, y)


def test_corrupted_newest_checkpoint_falls_back_to_the_previous(tmp_path):
    out = tmp_path / "run"
    assert cli("run", *CLI_ARGS, "--budget", "1000", "--out", str(out)).returncode == 0
    rd = RunDirectory(out)
    newest, previous = rd.checkpoint_files()[:2]
    newest.write_bytes(newest.read_bytes()[: newest.stat().st_size // 2])  # truncated
    with pytest.raises(CheckpointError, match="corrupted or truncated"):
        load_checkpoint(newest)
    env, used = load_latest(rd)
    assert used == previous


# -------------------------------------------------------------- divergence
def test_planted_nan_member_is_penalised_and_replaced():
    env = SEARLEnv(**TINY)
    env.reset(seed=1)
    with torch.no_grad():
        env.searl.population[1].agent.actor.out.weight.fill_(float("nan"))
    obs, reward, terminated, truncated, info = env.step(np.zeros(3, dtype=np.int64))
    rec = info["records"][1]
    assert rec["diverged"] is True and rec["fitness"] == float("-inf")
    # It is not the elite, and it only survives a tournament in which it was every entrant.
    assert info["selected"][0] != 1
    assert env.searl.population[0].agent.parameters_finite()
    assert info["selected"].count(1) < 2
    assert np.isfinite(reward) and env.observation_space.contains(obs)


def test_absurd_learning_rate_diverges_without_crashing():
    env = SEARLEnv(**{**TINY, "min_train_steps": 200})
    env.reset(seed=2)
    agent = env.searl.population[2].agent
    agent.actor_lr = agent.critic_lr = 1e12  # a test hook: bypasses the operators' clipping
    obs, reward, *_, info = env.step(np.zeros(3, dtype=np.int64))
    rec = info["records"][2]
    assert rec["diverged"] is True and rec["fitness"] == float("-inf")
    assert info["selected"][0] != 2
    obs, reward, *_, info = env.step(np.zeros(3, dtype=np.int64))  # the run goes on
    assert np.isfinite(info["best_fitness"])


class ExplodingPendulum(gym.Wrapper):
    def __init__(self, env, after: int = 30):
        super().__init__(env)
        self.count, self.after = 0, after

    def step(self, action):
        self.count += 1
        if self.count == self.after:
            raise RuntimeError("simulator exploded")
        return self.env.step(action)


class BrokenResetPendulum(gym.Wrapper):
    def reset(self, **kwargs):
        raise RuntimeError("cannot start the simulator")


@pytest.mark.parametrize("evaluator", ["lockstep", "sequential"])
def test_task_that_raises_in_its_first_reset_penalises_only_that_member(evaluator):
    env = SEARLEnv(**{**TINY, "evaluator": evaluator})
    env.reset(seed=4)
    env.searl.envs[1] = BrokenResetPendulum(env.searl.envs[1])
    obs, reward, *_, info = env.step(np.zeros(3, dtype=np.int64))
    rec = info["records"][1]
    assert rec["fitness"] == float("-inf") and "cannot start the simulator" in rec["error"]
    assert info["records"][0]["error"] is None and info["records"][2]["error"] is None
    assert np.isfinite(info["records"][0]["fitness"]) and np.isfinite(info["records"][2]["fitness"])
    assert not isinstance(env.searl.envs[1], BrokenResetPendulum)  # the broken copy was replaced


@pytest.mark.parametrize("evaluator", ["lockstep", "sequential"])
def test_task_that_raises_penalises_only_that_member(evaluator):
    env = SEARLEnv(**{**TINY, "evaluator": evaluator})
    env.reset(seed=4)
    env.searl.envs[0] = ExplodingPendulum(env.searl.envs[0])
    before = env.searl.interactions
    obs, reward, *_, info = env.step(np.zeros(3, dtype=np.int64))
    rec = info["records"][0]
    assert rec["fitness"] == float("-inf") and "simulator exploded" in rec["error"]
    assert all(r["error"] is None for r in info["records"][1:])
    assert info["selected"][0] != 0
    assert not isinstance(env.searl.envs[0], ExplodingPendulum)  # the broken copy was replaced
    assert info["interactions"] - before >= 30 + 2 * 200  # the failed member's steps are counted too


# ------------------------------------------------------------ safe loading
class RunsCode:
    def __reduce__(self):
        return (os.system, ("touch PWNED_MARKER",))


def test_checkpoint_with_code_is_refused(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"format": "autorl-gym-checkpoint", "version": 1, "payload": RunsCode()}, path)
    with pytest.raises(CheckpointError, match="not plain data"):
        load_checkpoint(path)
    with pytest.raises(CheckpointError):
        SEARLEnv.load(path)
    assert not Path("PWNED_MARKER").exists() and not (tmp_path / "PWNED_MARKER").exists()


def test_save_is_atomic_and_leaves_no_temp_files(tmp_path):
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, {"x": torch.ones(3)})
    with pytest.raises(TypeError, match=r"\['x'\]"):
        save_checkpoint(path, {"x": object()})  # refused before writing: the old file stays, no temp left
    assert torch.equal(load_checkpoint(path)["x"], torch.ones(3))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.pt"]


def test_non_checkpoint_files_are_refused(tmp_path):
    other = tmp_path / "weights.pt"
    torch.save({"state_dict": {}}, other)
    with pytest.raises(CheckpointError, match="not an autorl-gym checkpoint"):
        load_checkpoint(other)
    with pytest.raises(CheckpointError, match="no checkpoint file"):
        load_checkpoint(tmp_path / "missing.pt")


# --------------------------------------------------------------- bad input
def make(**kw):
    return SEARLEnv(**{**TINY, **kw})


def unknown_controller_run(tmp_path):
    out = tmp_path / "run"
    try:
        run_experiment(SEARLConfig.from_kwargs(controller="ppo", out=str(out), verbosity="quiet", **TINY))
    finally:
        assert not out.exists()


def stepped(action):
    env = make()
    env.reset(seed=0)
    return env.step(action)


def resumed_with(tmp_path, **overrides):
    env = make()
    env.reset(seed=0)
    return SEARLEnv.load(env.save(tmp_path / "r.pt"), **overrides)


BAD_INPUTS = [
    # (id, callable, exception, text the message must contain)
    ("unknown task", lambda p: make(task="NoSuchTask-v9"), ValueError, "NoSuchTask-v9"),
    ("discrete task for TD3", lambda p: make(task="CartPole-v1", algorithm="td3"), ValueError, "CartPole-v1"),
    ("tasks of two kinds in a pool", lambda p: make(task_pool=["Pendulum-v1", "CartPole-v1"]), ValueError, "different"),
    ("unknown task in pool", lambda p: make(task_pool=["Pendulum-v1", "Nope-v0"]), ValueError, "Nope-v0"),
    ("unknown key", lambda p: make(populaton_size=4), TypeError, "population_size"),
    ("population 1", lambda p: make(population_size=1), ValueError, "population_size=1"),
    ("tournament > population", lambda p: make(tournament_size=5), ValueError, "tournament_size=5"),
    ("negative budget", lambda p: make(budget=-10), ValueError, "budget=-10"),
    ("budget below one generation", lambda p: make(budget=100), ValueError, "budget=100"),
    ("budget spent by the first evaluation", lambda p: make(budget=300).reset(seed=0), ValueError, "budget=300"),
    ("string for int", lambda p: make(min_eval_steps="many"), TypeError, "many"),
    ("bool for int", lambda p: make(min_eval_steps=True), TypeError, "True"),
    ("nan learning rate", lambda p: make(actor_lr=float("nan")), ValueError, "nan"),
    ("lr out of clip range", lambda p: make(actor_lr=0.5), ValueError, "actor_lr=0.5"),
    ("unknown activation", lambda p: make(activation="gelu"), ValueError, "gelu"),
    ("hidden sizes over the cap", lambda p: make(hidden_sizes=[600]), ValueError, "600"),
    ("too many layers", lambda p: make(hidden_sizes=[8, 8, 8, 8]), ValueError, "[8, 8, 8, 8]"),
    ("hidden sizes not a list", lambda p: make(hidden_sizes="128"), TypeError, "128"),
    ("unknown trainer", lambda p: make(trainer="gpu"), ValueError, "gpu"),
    ("unknown reward", lambda p: make(reward="sharpe"), ValueError, "sharpe"),
    ("probability > 1", lambda p: make(new_layer_prob=1.5), ValueError, "1.5"),
    ("gamma > 1", lambda p: make(gamma=1.2), ValueError, "gamma=1.2"),
    ("zero batch", lambda p: make(batch_size=0), ValueError, "batch_size=0"),
    # controller names live in agents, so the run (not the core's config) refuses one, before writing anything
    ("unknown controller", lambda p: unknown_controller_run(p), ValueError, "ppo"),
    ("unknown section", lambda p: SEARLConfig.from_dict({"runn": {}}), TypeError, "runn"),
    ("action too short", lambda p: stepped(np.array([0, 1])), ValueError, "(2,)"),
    ("operator code 5", lambda p: stepped(np.array([0, 5, 1])), ValueError, "[5]"),
    ("operator code -1", lambda p: stepped(np.array([-1, 0, 1])), ValueError, "[-1]"),
    ("float action", lambda p: stepped(np.array([0.5, 1, 2])), ValueError, "0.5"),
    ("unknown reset option", lambda p: make().reset(seed=0, options={"tsk": "x"}), ValueError, "tsk"),
    ("resume changing the population", lambda p: resumed_with(p, population_size=5), ValueError, "population_size"),
    ("yaml file missing", lambda p: SEARLConfig.from_yaml(str(p / "nope.yaml")), ValueError, "nope.yaml"),
]


@pytest.mark.parametrize("case", BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_gives_one_clear_error(case, tmp_path):
    _, call, error, text = case
    with pytest.raises(error) as info:
        call(tmp_path)
    assert text in str(info.value)


def test_step_before_reset_and_after_termination():
    env = make(budget=1300)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3, dtype=np.int64))
    env.reset(seed=0)
    terminated = False
    while not terminated:
        *_, terminated, _, _ = env.step(np.zeros(3, dtype=np.int64))
    with pytest.raises(RuntimeError, match="terminated"):
        env.step(np.zeros(3, dtype=np.int64))


def test_registered_id():
    assert "autorl_gym/SEARL-v0" in gym.registry
    assert autorl_gym.SEARLEnv is SEARLEnv


# ------------------------------------------------------------ run directories that survive kills
def tiny_run(path: Path, budget: str = "1000") -> Path:
    args = [a if a != "2800" else budget for a in CLI_ARGS]
    done = cli("run", *args, "--out", str(path), "--test-episodes", "1")
    assert done.returncode == 0, done.stderr
    return path


def test_torn_last_lineage_line_is_dropped_and_resume_show_plot_still_work(tmp_path):
    run = tiny_run(tmp_path / "run")
    whole = RunDirectory(run).read_lineage()
    with open(run / "lineage.jsonl", "a", encoding="utf-8") as f:
        f.write('{"generation": 99, "id": 12')  # a short write: the process died mid-line
    with open(run / "progress.csv", "a", encoding="utf-8") as f:
        f.write("99,123")  # and mid-row
    assert RunDirectory(run).read_lineage() == whole
    assert len(RunDirectory(run).read_progress()) == len(progress_rows(run)) - 1
    for args in (("show", str(run)), ("resume", str(run), "--budget", "1400")):
        result = cli(*args)
        assert result.returncode == 0, result.stderr
    assert all(r["generation"] != 99 for r in RunDirectory(run).read_lineage())


@pytest.mark.parametrize("which", ["progress", "lineage"])
def test_a_kill_during_the_log_rewrite_of_a_resume_leaves_the_old_file_whole(tmp_path, which):
    run = RunDirectory(tiny_run(tmp_path / "run"))
    before = run.progress.read_bytes(), run.lineage.read_bytes()
    # a real SIGKILL in the middle of writing the new file (after part of it is written)
    script = textwrap.dedent(
        f"""
        import os, signal
        import autorl_gym.app.run_directory as runner
        real = runner.atomic_write
        def dies(path, write):
            if path.name == {run.progress.name if which == "progress" else run.lineage.name!r}:
                def half(f):
                    f.write(b"generation,interac")
                    f.flush()
                    os.kill(os.getpid(), signal.SIGKILL)
                return real(path, half)
            return real(path, write)
        runner.atomic_write = dies
        runner.RunDirectory({str(run.path)!r}).truncate_logs(0)
        """
    )
    killed = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=120)
    assert killed.returncode == -signal.SIGKILL
    if which == "progress":  # killed in the first rewrite: both files are the old ones
        assert (run.progress.read_bytes(), run.lineage.read_bytes()) == before
    else:  # progress.csv was rewritten (whole, generation 0 only), lineage.jsonl is the old one, whole
        assert run.lineage.read_bytes() == before[1]
        assert [r["generation"] for r in run.read_progress()] == [0.0]
    resumed = cli("resume", str(run.path), "--budget", "1400")  # and the next start cleans up and goes on
    assert resumed.returncode == 0, resumed.stderr
    assert not list(run.path.glob(".*.tmp-*"))


def test_leftover_temporary_files_are_removed_on_resume(tmp_path):
    run = tiny_run(tmp_path / "run")
    leftovers = [run / "checkpoints" / ".gen_000009.pt.tmp-4242", run / ".progress.csv.tmp-4242"]
    for path in leftovers:
        path.write_bytes(b"half a file")
    result = cli("resume", str(run), "--budget", "1400")
    assert result.returncode == 0, result.stderr
    assert not any(path.exists() for path in leftovers)


def test_a_resume_that_cannot_make_progress_stops_with_one_error(tmp_path):
    run = RunDirectory(tiny_run(tmp_path / "run", budget="600"))
    newest = run.checkpoint_files()[0]
    data = load_checkpoint(newest)
    for member in data["searl"]["population"]:
        for weights in member["agent"]["weights"].values():
            for tensor in weights.values():
                tensor.fill_(float("nan"))
    save_checkpoint(newest, data)
    result = cli("resume", str(run.path), "--budget", "100000", timeout=120)
    assert result.returncode != 0 and "spent no interactions" in result.stderr and "Traceback" not in result.stderr


def test_a_run_that_cannot_make_progress_stops_with_one_error(tmp_path):
    env = SEARLEnv(**TINY)
    env.reset(seed=0)
    with torch.no_grad():
        for member in env.searl.population:
            for p in member.agent.actor.parameters():
                p.fill_(float("nan"))
    with pytest.raises(RuntimeError, match="spent no interactions"):
        env.step(np.zeros(3, dtype=np.int64))


def test_one_process_per_run_directory(tmp_path):
    run = tmp_path / "run"
    # a budget the first process cannot finish before the second tries (it is killed below): 2,800 interactions
    # ran out in about a second on a fast CPU, and a finished run's lock is free while its process still exits
    proc = subprocess.Popen(
        [sys.executable, "-m", "autorl_gym", "run", *CLI_ARGS, "--budget", "400000", "--out", str(run)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.time() + 120
        while not (run / "progress.csv").exists() and time.time() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert proc.poll() is None, "the run ended before the second process could try"
        second = cli("resume", str(run))
        assert second.returncode != 0
        assert f"in use by process {proc.pid}" in second.stderr and "one process per run directory" in second.stderr
    finally:
        proc.kill()
        proc.wait()
    # the lock died with its process: a resume (or a run into a fresh directory) goes on
    resumed = cli("resume", str(run), "--budget", "1000")
    assert resumed.returncode == 0 or "no usable checkpoint" in resumed.stderr, resumed.stderr


def test_nothing_is_written_for_a_bad_run_and_a_dead_end_directory_can_start_again(tmp_path):
    run = tmp_path / "run"
    bad = cli("run", *CLI_ARGS, "--task", "NoSuchTask-v0", "--out", str(run))
    assert bad.returncode != 0 and "NoSuchTask-v0" in bad.stderr
    assert not run.exists()  # validated before anything was written
    run.mkdir()
    (run / "config.yaml").write_text("run: {}\n")  # a run killed before its first checkpoint left only this
    (run / "progress.csv").write_text("generation\n0\n")
    started = cli("run", *[a if a != "2800" else "600" for a in CLI_ARGS], "--out", str(run), "--test-episodes", "0")
    assert started.returncode == 0, started.stderr
    assert RunDirectory(run).checkpoint_files() and "Pendulum-v1" in (run / "config.yaml").read_text()


def test_a_directory_with_foreign_files_is_refused(tmp_path):
    run = tmp_path / "theirs"
    run.mkdir()
    (run / "results.csv").write_text("another tool's file\n")
    refused = cli("run", *CLI_ARGS, "--out", str(run))
    assert refused.returncode != 0 and "did not write (results.csv)" in refused.stderr
    assert sorted(p.name for p in run.iterdir()) == ["results.csv"]  # nothing written


# ------------------------------------------------------------ a checkpoint is data
def saved_payload(tmp_path: Path) -> tuple[SEARLEnv, dict]:
    env = SEARLEnv(**TINY)
    env.reset(seed=1)
    return env, load_checkpoint(env.save(tmp_path / "good.pt"))


def test_a_task_id_that_imports_a_module_is_refused_on_load(tmp_path, monkeypatch):
    (tmp_path / "evilmod.py").write_text(f"open({str(tmp_path / 'RAN')!r}, 'w').write('code ran')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    _, data = saved_payload(tmp_path)
    data["config"]["run"]["task"] = data["task"] = "evilmod:Pendulum-v1"
    save_checkpoint(tmp_path / "evil.pt", data)
    with pytest.raises(CheckpointError, match="allow_imports=True"):
        SEARLEnv.load(tmp_path / "evil.pt")
    assert not (tmp_path / "RAN").exists()  # nothing was imported


@pytest.mark.parametrize(
    "damage, needle",
    [
        # refused by the code's limits before the run's caps or the task are consulted
        (
            lambda d: d["searl"]["population"][0]["agent"]["arch"]["critic_1"].update(hidden_sizes=[10**8]),
            "hidden size 100000000: must be an integer in 1..65,536",
        ),
        (lambda d: d["searl"]["population"][0]["agent"]["arch"]["critic_1"].update(hidden_sizes=[600]), "caps"),
        (lambda d: d["searl"]["population"][0]["agent"]["arch"]["actor"].update(in_dim=10**7), "the task needs"),
        (
            lambda d: d["searl"]["population"][0]["agent"]["arch"]["actor"].update(
                in_dim=2**31 - 1, hidden_sizes=[512]
            ),
            "GiB, more than half this machine's memory",
        ),  # 4 TiB
        # a config that cannot run on this machine is the checkpoint's fault, not the caller's: fall back
        (lambda d: d["config"]["run"].update(device="cuda"), "cannot run here: invalid device='cuda'"),
        (lambda d: d["config"]["run"].update(replay_capacity=10**12), "cannot run here"),
        (lambda d: d["searl"].update(population=d["searl"]["population"] * 1000), "population_size=3"),
        (lambda d: d["searl"].update(population=[]), "population_size=3"),
        (lambda d: d["searl"]["population"][1]["agent"].update(actor_lr=-0.1), "actor_lr=-0.1"),
        (lambda d: d["searl"].update(interactions=-5), "negative counters"),
        (lambda d: d["searl"].pop("rngs"), "rngs"),
        (lambda d: d["searl"]["replay"].update(size=10**9), "replay"),
        (lambda d: d.update(task=12), "task"),
    ],
)
def test_every_malformed_checkpoint_gives_one_checkpoint_error_and_resume_falls_back(tmp_path, damage, needle):
    env, data = saved_payload(tmp_path)
    damage(data)
    save_checkpoint(tmp_path / "bad.pt", data)
    with pytest.raises(CheckpointError, match=re.escape(needle)):
        SEARLEnv.load(tmp_path / "bad.pt")
    run = RunDirectory(tmp_path / "run")
    run.checkpoints.mkdir(parents=True)
    os.replace(tmp_path / "good.pt", run.checkpoint_path(1))
    os.replace(tmp_path / "bad.pt", run.checkpoint_path(2))
    loaded, path = load_latest(run)  # the newest is malformed: the previous one is used
    assert path == run.checkpoint_path(1)


def test_a_lineage_with_a_parent_cycle_does_not_hang_show(tmp_path):
    run = tiny_run(tmp_path / "run", budget="600")
    records = RunDirectory(run).read_lineage()
    last = max(r["generation"] for r in records)
    looped = [dict(r, parent_id=r["id"]) if r["generation"] == last else r for r in records]  # each its own parent
    (run / "lineage.jsonl").write_text("".join(json.dumps(r) + "\n" for r in looped))
    result = cli("show", str(run))
    assert result.returncode == 0, result.stderr


@pytest.mark.parametrize(
    "settings, needle",
    [
        (dict(device="cuda:7"), "CUDA device"),
        (dict(device="bogus"), "device='bogus'"),
        (dict(replay_capacity=10**13), "GiB"),
        (dict(population_size=10**30), "population_size"),
        (dict(torch_threads=10**30), "torch_threads"),
        (dict(hidden_sizes=[10**8], max_units=10**8), "max_units"),
    ],
)
def test_sizes_and_devices_that_cannot_run_are_refused_up_front(settings, needle):
    with pytest.raises(ValueError, match=re.escape(needle)):
        SEARLEnv(**{**TINY, **settings})


# ------------------------------------------------------------ hostile or absurd input
BOMB = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join([f'*{chr(97 + i)}'] * 9)}]\n" for i in range(8)
)  # 9^9 strings if expanded


@pytest.mark.parametrize(
    "text, needle",
    [
        (BOMB, "aliases are not allowed"),
        ("0\n", "must be a mapping"),
        ("[]\n", "must be a mapping"),
        ("run:\n  budget: 5000\nrun:\n  budget: 6000\n", "duplicate keys ['run']"),
        ("run:\n  task: Pendulum-v1\n  task: Hopper-v5\n", "duplicate keys ['task']"),
        ("run:\n  budget: [" + ", ".join(["1"] * 5000) + "]\n", "must be an integer"),
    ],
)
def test_hostile_config_files_give_one_bounded_error_quickly(tmp_path, text, needle):
    path = tmp_path / "config.yaml"
    path.write_text(text)
    script = textwrap.dedent(
        f"""
        import resource, sys
        resource.setrlimit(resource.RLIMIT_AS, (2 * 1024**3, 2 * 1024**3))  # a bomb would need far more
        from autorl_gym.config import SEARLConfig
        try:
            SEARLConfig.from_yaml({str(path)!r})
        except (TypeError, ValueError) as exc:
            print(exc)
            sys.exit(3)
        """
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert result.returncode == 3, result.stderr[-2000:]
    assert needle in result.stdout and len(result.stdout) < 1000


def test_a_config_device_stream_is_not_read_to_the_end(tmp_path):
    with pytest.raises(ValueError, match="config file '/dev/zero' is not a regular file"):
        SEARLConfig.from_yaml("/dev/zero")  # not read at all
    big = tmp_path / "big.yaml"
    big.write_text("run:\n" + "#" * 1_000_001)
    with pytest.raises(ValueError, match="larger than 1,000,000 bytes"):
        SEARLConfig.from_yaml(str(big))


def test_resume_budget_zero_is_refused(tmp_path):
    run = tiny_run(tmp_path / "run", budget="600")
    result = cli("resume", str(run), "--budget", "0")
    assert result.returncode != 0 and "--budget" in result.stderr


def test_an_infinite_action_is_reported_as_such():
    env = SEARLEnv(**TINY)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="not inf or nan"):
        env.step(np.array([0.0, np.inf, 1.0]))


def test_a_filesystem_error_is_one_line_naming_the_path(tmp_path):
    (tmp_path / "a_file").write_text("not a directory\n")
    result = cli("run", *CLI_ARGS, "--out", str(tmp_path / "a_file" / "run"))
    assert result.returncode != 0 and "Traceback" not in result.stderr
    assert str(tmp_path / "a_file") in result.stderr


def test_a_full_disk_is_one_line_naming_the_path(tmp_path):
    run = tmp_path / "run"
    script = textwrap.dedent(
        f"""
        import errno, os, sys
        def full(fd):
            raise OSError(errno.ENOSPC, "No space left on device")
        os.fsync = full  # every atomic write (config, checkpoints) now fails as on a full disk
        from autorl_gym.app.cli import main
        sys.argv = ["autorl-gym", "run", *{CLI_ARGS!r}, "--out", {str(run)!r}]
        main()
        """
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode != 0 and "Traceback" not in result.stderr
    assert "No space left on device" in result.stderr and str(run) in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not list(run.glob(".*.tmp-*"))  # the failed temporary file was cleaned up


# ------------------------------------------------------------------ every YAML file read the same bounded way
def test_the_duplicate_key_check_is_one_pass():
    """Regression: duplicates were counted per key (quadratic: 20k keys took 11 s, 110k keys 746 s). Now one pass
    over the keys; duplicates are still found, unhashable (list) keys included."""
    from autorl_gym.coercion import load_yaml

    many = load_yaml("".join(f"k{i}: {i}\n" for i in range(20_000)), "text")
    assert len(many) == 20_000 and many["k19999"] == 19_999
    with pytest.raises(ValueError, match=r"duplicate keys \['\[1, 2\]', 'a'\]"):
        load_yaml("a: 1\nb: 2\na: 3\n[1, 2]: 1\n[1, 2]: 2\n", "text")


def test_plot_reads_config_yaml_as_every_config_is(tmp_path):
    """Regression: `plot` read a run's config.yaml with plain yaml.safe_load (an alias bomb took 4.2 GB and 64 s)
    and a FIFO there made it hang. Now the one bounded reader: the title falls back to the directory's name."""
    from autorl_gym.app.run_logs import _task_name

    run_dir = RunDirectory(tmp_path / "bomb")
    run_dir.path.mkdir()
    run_dir.config.write_text(BOMB)
    assert _task_name(run_dir) == "bomb"
    fifo_dir = RunDirectory(tmp_path / "fifo")
    fifo_dir.path.mkdir()
    os.mkfifo(fifo_dir.config)
    assert _task_name(fifo_dir) == "fifo"  # returns at once: nothing opens the FIFO
    with pytest.raises(ValueError, match="is not a regular file"):
        SEARLConfig.from_yaml(str(fifo_dir.config))
    run_dir.config.write_text("run:\n  task: CartPole-v1\n")
    assert _task_name(run_dir) == "CartPole-v1"


# ------------------------------------------------------------------ nothing in a run directory is followed out of it
def test_a_linked_lock_is_refused_and_the_linked_file_is_untouched(tmp_path):
    """Regression: with `.lock` a symbolic link to a user's file, `run --out` and `resume` truncated that file and
    wrote their PID line into it. Now both refuse with one line; the file keeps its bytes."""
    precious = tmp_path / "thesis.txt"
    precious.write_text("three years of work\n")
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    (fresh / ".lock").symlink_to(precious)
    done = cli("run", *CLI_ARGS, "--out", str(fresh))
    assert done.returncode != 0 and ".lock' is a symbolic link" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    run = tiny_run(tmp_path / "run", budget="600")
    (run / ".lock").unlink()
    (run / ".lock").symlink_to(precious)
    done = cli("resume", str(run), "--budget", "1200")
    assert done.returncode != 0 and "is a symbolic link" in done.stderr
    assert precious.read_text() == "three years of work\n"


def test_a_dangling_log_link_creates_nothing_and_a_linked_plots_folder_is_refused(tmp_path):
    """A dangling link in place of lineage.jsonl would have created its target; a linked plots/ received the PNGs
    elsewhere. Both refused with one line, nothing written outside the run directory."""
    outside = tmp_path / "outside"
    outside.mkdir()
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    (fresh / "lineage.jsonl").symlink_to(outside / "created.jsonl")
    done = cli("run", *CLI_ARGS, "--out", str(fresh))
    assert done.returncode != 0 and "lineage.jsonl' is a symbolic link" in done.stderr
    assert not (outside / "created.jsonl").exists()
    with pytest.raises(RunLinkError, match="is a symbolic link"):  # the opener itself, should a link appear later
        _append(fresh / "lineage.jsonl")
    run = tiny_run(tmp_path / "run", budget="600")
    (run / "plots").symlink_to(outside, target_is_directory=True)
    done = cli("plot", str(run))
    assert done.returncode != 0 and "plots' is a symbolic link" in done.stderr
    assert list(outside.iterdir()) == []


def test_an_atomic_write_replaces_a_link_and_never_writes_through_a_planted_temporary_one(tmp_path):
    from autorl_gym.checkpoint import atomic_write

    target = tmp_path / "target.txt"
    target.write_text("keep")
    link = tmp_path / "file.txt"
    link.symlink_to(target)
    planted = tmp_path / f".file.txt.tmp-{os.getpid()}"
    planted.symlink_to(target)
    atomic_write(link, lambda f: f.write(b"new"))
    assert target.read_text() == "keep" and not link.is_symlink() and link.read_text() == "new"


def test_a_run_on_a_module_task_is_only_read_back_with_allow_imports(tmp_path):
    """Regression: `evaluate` built the task named inside best_agent.pt and a random-search `resume` the task of
    config.yaml's trial plan, importing a module found beside the run. Every file of a run directory is data:
    `resume`, `show` and `evaluate` refuse a module:Env task with one line unless `--allow-imports` is given, and
    then they work."""
    marker = tmp_path / "IMPORTED"
    (tmp_path / "evilmod.py").write_text(f"open({str(marker)!r}, 'a').write('imported\\n')\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    task = ["--task", "evilmod:Pendulum-v1"]
    args = [a for a in CLI_ARGS if a not in ("--task", "Pendulum-v1")]
    runs = {
        "searl": [*task, *[a if a != "2800" else "600" for a in args], "--test-episodes", "1"],
        "random-search": [*task, "--method", "random-search", "--trials", "2", "--budget", "800",
                          "--min-eval-steps", "200", "--hidden-sizes", "8", "--min-train-steps", "10",
                          "--test-episodes", "1", "--torch-threads", "1", "--verbosity", "quiet"],
    }  # fmt: skip
    for name, options in runs.items():
        done = cli("run", *options, "--out", str(tmp_path / name), env=env)
        assert done.returncode == 0, done.stderr  # the user's own task id, given on the command line: imported
    marker.unlink()
    refusals = [("resume", "searl", "--budget", "1200"), ("resume", "random-search"), ("show", "searl"),
                ("evaluate", "searl", "--episodes", "1"), ("evaluate", "searl", "--agent", "elite")]  # fmt: skip
    for command, name, *more in refusals:
        done = cli(command, str(tmp_path / name), *more, env=env)
        assert done.returncode != 0 and "would import a module" in done.stderr and "--allow-imports" in done.stderr
        assert len(done.stderr.strip().splitlines()) == 1, (command, done.stderr)
        assert not marker.exists(), command  # nothing was imported
    done = cli("evaluate", str(tmp_path / "searl"), "--episodes", "1", "--allow-imports", env=env)
    assert done.returncode == 0 and marker.exists(), done.stderr
    done = cli("resume", str(tmp_path / "searl"), "--budget", "1200", "--allow-imports", env=env)
    assert done.returncode == 0, done.stderr


# ------------------------------------------------------------------ best_agent.pt is checked as a checkpoint is
@pytest.fixture(scope="module")
def best_agent_run(tmp_path_factory) -> Path:
    return tiny_run(tmp_path_factory.mktemp("best") / "run", budget="600")


def damaged_best_agent(run: Path, tmp_path: Path, damage) -> Path:
    data = torch.load(run / "best_agent.pt", weights_only=True)
    damage(data)
    copy = tmp_path / "run"
    if not copy.exists():
        import shutil

        shutil.copytree(run, copy)
    save_checkpoint(copy / "best_agent.pt", {k: v for k, v in data.items() if k not in ("format", "version")})
    return copy


@pytest.mark.parametrize(
    "damage, needle",
    [
        (lambda d: d["agent"]["arch"]["actor"].update(hidden_sizes=[10**8]), "hidden size 100000000"),
        (lambda d: d["agent"]["arch"]["critic_1"].update(hidden_sizes=[65_536] * 64), "more than half this machine"),
        (lambda d: d["agent"].update(kind="ppo"), "agent kind 'ppo'"),
        (lambda d: d["agent"]["arch"].pop("critic_2"), "networks"),
        (lambda d: d.pop("task"), "missing ['task']"),
        (lambda d: d["agent"]["arch"]["actor"].update(hidden_sizes=[16]), "size mismatch"),  # weights of [8]
        (lambda d: d["agent"]["arch"]["actor"].update(activation="sigmoid"), "activation 'sigmoid'"),
    ],
    ids=["huge", "over-memory", "kind", "networks", "keys", "shape", "activation"],
)
def test_a_malformed_best_agent_is_one_checkpoint_error(best_agent_run, tmp_path, damage, needle):
    """Regression: best_agent.pt was not checked at all (a member of 10^8 units reached 4.9 GB before a
    traceback). Now every fault is one CheckpointError, and `evaluate` and `show` say it in one line."""
    run = damaged_best_agent(best_agent_run, tmp_path, damage)
    with pytest.raises(CheckpointError, match=re.escape(needle)):
        load_best_agent(run / "best_agent.pt")
    done = cli("evaluate", str(run), "--episodes", "1")
    assert done.returncode != 0 and "is malformed" in done.stderr and len(done.stderr.strip().splitlines()) == 1


def test_evaluate_refuses_a_best_agent_that_cannot_act_in_its_task(best_agent_run, tmp_path):
    run = damaged_best_agent(best_agent_run, tmp_path, lambda d: d.update(task="MountainCarContinuous-v0"))
    done = cli("evaluate", str(run), "--episodes", "1")
    assert done.returncode != 0 and "the agent reads 3 observation values" in done.stderr
    run = damaged_best_agent(best_agent_run, tmp_path, lambda d: d.update(task="CartPole-v1"))
    done = cli("evaluate", str(run), "--episodes", "1")
    assert done.returncode != 0 and "cannot act in 'CartPole-v1'" in done.stderr


def test_deep_yaml_and_huge_task_ids_give_one_bounded_line():
    """Regression: thousands of nested brackets gave a RecursionError traceback; a 30,000-character task id was
    printed whole (a 120 KB line)."""
    with pytest.raises(ValueError, match="nested too deeply"):
        SEARLConfig.from_yaml("run:\n  task: " + "[" * 20_000 + "]" * 20_000 + "\n")
    done = cli("run", "--task", "x" * 30_000, "--budget", "1000", "--verbosity", "quiet")
    assert done.returncode != 0 and len(done.stderr) < 2_000 and len(done.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "settings, needle",
    [
        (dict(task="Pendulum-v1", hidden_sizes=[65_536] * 3, max_units=65_536), "GiB to train, this machine has"),
        (dict(task="CartPole-v1", atoms=10_000, hidden_sizes=[65_536] * 2, max_units=65_536), "GiB to train"),
        (dict(task="CartPole-v1", n_step=10**9), "invalid n_step=1000000000: must be 1 to 1,000"),
        (dict(task="CartPole-v1", fitness_history=10**9), "invalid fitness_history=1000000000"),
        (dict(task="CartPole-v1", atoms=10**8), "invalid atoms=100000000: must be 2 to 10,000"),
        (dict(task="Pendulum-v1", batch_size=10**8, replay_capacity=10**8), "invalid batch_size=100000000"),
    ],
    ids=["td3-networks", "dqn-networks", "n-step", "history", "atoms", "batch"],
)
def test_sizes_inside_the_caps_that_cannot_run_are_refused_before_anything_is_built(settings, needle):
    """Regression: --n-step 1e9 hung in the n-step loop, --fitness-history 1e9 asked for 7.45 GiB, hidden sizes of
    65,536 x 3 tried 17 GB, --atoms 1e8 51 GB: each now has its bound, and the start networks' memory is
    estimated against the machine's before they are built."""
    start = time.perf_counter()
    with pytest.raises(ValueError, match=re.escape(needle)):
        SEARLEnv(**settings, population_size=4, budget=10_000).reset(seed=0)
    assert time.perf_counter() - start < 30  # refused, not attempted


def test_a_population_too_large_to_start_within_reason_is_refused_at_once():
    """Regression: a population of 10,000 built every member (101 s, 2.5 GB) and played its start evaluation
    before the budget refused it; the population is now capped, so the refusal costs nothing."""
    start = time.perf_counter()
    with pytest.raises(ValueError, match=re.escape("invalid population_size=10000: must be 2 to 1000")):
        SEARLEnv(task="Pendulum-v1", population_size=10_000, budget=10**9)
    done = cli("run", "--population-size", "10000", "--budget", "1000000000", "--verbosity", "quiet")
    assert done.returncode != 0 and "population_size=10000" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    assert time.perf_counter() - start < 30


def test_resume_may_move_a_run_to_another_device(tmp_path):
    """`resume --device cpu` continues a run whose checkpoints were written for a device this machine lacks."""
    run = tiny_run(tmp_path / "run", budget="600")
    for path in RunDirectory(run).checkpoint_files():
        data = load_checkpoint(path)
        data["config"]["run"]["device"] = "cuda"
        save_checkpoint(path, {k: v for k, v in data.items() if k not in ("format", "version")})
    done = cli("resume", str(run), "--budget", "1200")  # each checkpoint skipped with a warning, then one error
    assert done.returncode != 0 and "no usable checkpoint" in done.stderr.splitlines()[-1]
    assert "cannot run here" in done.stderr
    done = cli("resume", str(run), "--budget", "1200", "--device", "cpu")
    assert done.returncode == 0, done.stderr


def test_logs_are_read_bounded_from_regular_files_only(tmp_path):
    """Regression: progress.csv linked to /dev/zero reached a MemoryError at 5.5 GB, a 368 MB CSV given to compare
    took 9.7 GB, a FIFO as progress.csv made resume and plot hang. Now one line each, at once."""
    run = tiny_run(tmp_path / "run", budget="600")
    rd = RunDirectory(run)
    (run / "progress.csv").rename(tmp_path / "progress.csv")
    os.mkfifo(run / "progress.csv")
    for command in (("plot", str(run)), ("compare", str(run), "--out", str(tmp_path / "c.png"))):
        done = cli(*command, timeout=60)  # returns at once (compare: "has no progress.csv", the file check)
        assert done.returncode != 0 and "progress.csv" in done.stderr and len(done.stderr.splitlines()) == 1
    (run / "progress.csv").unlink()
    with open(run / "progress.csv", "wb") as f:  # a sparse file larger than any progress log
        f.truncate(65 * 2**20)
    with pytest.raises(ValueError, match=r"is 68,157,440 bytes: a run's progress.csv is a regular file of at most"):
        rd.read_progress()
    (run / "progress.csv").unlink()
    (run / "progress.csv").symlink_to("/dev/zero")
    with pytest.raises(RuntimeError, match="is a symbolic link"):
        rd.read_progress()
    (run / "progress.csv").unlink()
    os.replace(tmp_path / "progress.csv", run / "progress.csv")
    assert rd.read_progress()  # and a regular log reads as before


@pytest.mark.parametrize("key", ["fitness", "operator", "parent_id", "slot", "id"])
def test_lineage_records_missing_a_key_are_dropped_not_a_traceback(tmp_path, key):
    """Regression: a lineage record without one of its keys made `plot` or `show` raise a KeyError or TypeError.
    Now such a record is dropped with a warning, as a torn line is."""
    run = tiny_run(tmp_path / "run", budget="600")
    records = RunDirectory(run).read_lineage()
    records[-1].pop(key)
    (run / "lineage.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    assert len(RunDirectory(run).read_lineage()) == len(records) - 1
    for command in ("plot", "show"):
        done = cli(command, str(run))
        assert done.returncode == 0, (command, done.stderr)


def test_a_non_numeric_log_value_and_an_unwritable_plot_folder_are_one_line(tmp_path, monkeypatch):
    """Regression: `compare` on a non-numeric value and `plot` into a read-only directory gave tracebacks."""
    from click.testing import CliRunner

    import autorl_gym.app.plots as plots
    from autorl_gym.app.cli import main

    run = tiny_run(tmp_path / "run", budget="600")
    text = (run / "progress.csv").read_text().splitlines()
    header, row = text[0].split(","), text[1].split(",")
    row[header.index("interactions")] = "many"
    bad = tmp_path / "bad"
    shutil.copytree(run, bad)
    (bad / "progress.csv").write_text("\n".join([text[0], ",".join(row), *text[2:]]) + "\n")
    done = cli("compare", str(bad), "--out", str(tmp_path / "c.png"))
    assert done.returncode != 0 and "'many'" in done.stderr and len(done.stderr.strip().splitlines()) == 1

    def read_only(*args, **kwargs):
        raise PermissionError(13, "Permission denied", str(run / "plots" / "elite_return.png"))

    monkeypatch.setattr(plots, "save", read_only)  # root may write anywhere: the refusal the OS would give
    result = CliRunner().invoke(main, ["plot", str(run)])
    assert result.exit_code != 0 and "PermissionError" in result.output and "Traceback" not in result.output
