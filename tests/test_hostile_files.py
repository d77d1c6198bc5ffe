"""Hostile torch files and controller files: bounded before anything is built, one line naming the file.

Every torch file autorl-gym reads (checkpoints, ``best_agent.pt``, a saved controller's ``policy.pt``) goes
through :func:`autorl_gym.checkpoint.load_torch_file`; each case here is a real file on disk.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import struct
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import pytest
import torch
import yaml

from agents import LearnedMutationPolicy, SlotPolicy, load_learned
from autorl_gym import SEARLEnv, load_agent
from autorl_gym.app.runner import RunDirectory, check_resumable, load_best_agent, load_latest
from autorl_gym.checkpoint import CheckpointError, load_checkpoint, load_torch_file, save_checkpoint
from tests.tiny import tiny

RUN_ARGS = ["--task", "Pendulum-v1", "--population-size", "2", "--min-eval-steps", "50", "--hidden-sizes", "8",
            "--min-train-steps", "150", "--torch-threads", "1", "--verbosity", "quiet", "--seed", "5",
            "--test-episodes", "1"]  # fmt: skip
SETTINGS = tiny(population_size=3, budget=1500)


def cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "autorl_gym", *args], capture_output=True, text=True, timeout=timeout)


def one_line(done: subprocess.CompletedProcess) -> str:
    assert done.returncode != 0, done.stdout
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    return lines[0]


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """A finished tiny run: best_agent.pt and three checkpoints."""
    out = tmp_path_factory.mktemp("hostile") / "run"
    done = cli("run", *RUN_ARGS, "--budget", "1000", "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert len(RunDirectory(out).checkpoint_files()) >= 2
    return out


@pytest.fixture(scope="module")
def controller(tmp_path_factory) -> Path:
    """A saved (untrained) SlotPolicy of the tiny run's spaces."""
    env = SEARLEnv(**SETTINGS)
    out = SlotPolicy(env.observation_space, env.action_space, hidden_sizes=(16,), seed=0).save(
        tmp_path_factory.mktemp("controller") / "slot"
    )
    env.close()
    return out


def copy_of(path: Path, tmp_path: Path) -> Path:
    target = tmp_path / path.name
    shutil.copytree(path, target)
    return target


def deflated(path: Path) -> None:
    """Rewrite the torch file ``path`` with its tensors zip-deflated (torch itself would read it)."""
    with zipfile.ZipFile(path) as source:
        entries = [(info.filename, source.read(info)) for info in source.infolist()]
    with zipfile.ZipFile(path, "w") as target:
        for name, data in entries:
            method = zipfile.ZIP_DEFLATED if "/data/" in name else zipfile.ZIP_STORED
            target.writestr(name, data, compress_type=method)


def payload(path: Path) -> dict:
    return {k: v for k, v in load_checkpoint(path).items() if k not in ("format", "version")}


# ------------------------------------------------------------------------------------ 1. compressed tensors
def test_a_compressed_torch_file_is_refused_before_torch_inflates_it(run, controller, tmp_path):
    """Regression: a zip-deflated tensor was inflated inside torch.load before any check (a 1 MB file cost
    1.26 GB), and a deflated checkpoint was accepted. Now each torch file's archive is checked first, and a resume
    falls back from a compressed newest checkpoint."""
    bomb = tmp_path / "bomb.pt"
    save_checkpoint(bomb, {"zeros": torch.zeros(50_000_000)})  # 200 MB of zeros
    deflated(bomb)
    assert bomb.stat().st_size < 1_000_000
    start = time.perf_counter()
    with pytest.raises(CheckpointError, match=r"entry 'archive/data/0' is compressed \(zip method 8\)"):
        load_checkpoint(bomb)
    assert time.perf_counter() - start < 1.0
    copy = copy_of(run, tmp_path)
    deflated(copy / "best_agent.pt")
    with pytest.raises(CheckpointError, match="is compressed"):
        load_agent(copy)
    slot = copy_of(controller, tmp_path)
    deflated(slot / "policy.pt")
    with pytest.raises(ValueError, match=re.escape(f"{str(slot / 'policy.pt')!r}") + ".* is compressed"):
        SlotPolicy.load(slot)
    rd = RunDirectory(copy)
    newest, previous = rd.checkpoint_files()[:2]
    deflated(newest)
    with pytest.raises(CheckpointError, match=re.escape(str(newest)) + ".* is compressed"):
        SEARLEnv.load(newest)
    env, used = load_latest(rd)
    assert used == previous
    env.close()


def test_entries_declaring_more_than_the_file_and_repeating_views_are_refused(tmp_path):
    """A stored entry whose central directory declares more bytes than it holds, and a tensor that is a view
    repeating a 4-byte storage 10^8 times (a network built to its shape would be 400 MB), are refused."""
    path = tmp_path / "declares.pt"
    torch.save({"w": torch.ones(16)}, path)
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as archive:
        start = archive.start_dir
    at = data.index(b"PK\x01\x02", start)  # the first central directory record: data.pkl
    data[at + 24 : at + 28] = struct.pack("<I", 2**31)  # its uncompressed size
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="declares 2,147,483,648 bytes, more than it holds"):
        load_torch_file(path)
    views = tmp_path / "views.pt"
    torch.save({"w": torch.zeros(1).expand(10**8)}, views)
    assert views.stat().st_size < 10_000
    with pytest.raises(CheckpointError, match="tensors declare 400,000,000 bytes, more than the file's"):
        load_torch_file(views)
    legacy = tmp_path / "legacy.pt"
    torch.save({"w": torch.ones(4)}, legacy, _use_new_zipfile_serialization=False)
    with pytest.raises(CheckpointError, match="not the zip archive torch.save writes"):
        load_torch_file(legacy)


# ----------------------------------------------------------------- 2. declared sizes compared before building
def test_a_best_agent_declaring_more_than_its_weights_is_refused_before_building(run, tmp_path):
    """Regression: a 7.9 KB best_agent.pt whose architecture declares large layers built them (2.2 GB) before the
    weights were found not to fit. Now the architecture is compared with the file's own tensors first."""
    copy = copy_of(run, tmp_path)
    data = payload(copy / "best_agent.pt")
    data["agent"]["arch"]["critic_1"].update(hidden_sizes=[4_000, 4_000], max_units=65_536)
    save_checkpoint(copy / "best_agent.pt", data)
    assert (copy / "best_agent.pt").stat().st_size < 20_000
    start = time.perf_counter()
    needle = r"critic_1 weights: size mismatch for 'hidden.0.weight': \[\d+, 4\] saved, \[4000, 4\] declared by its"
    with pytest.raises(CheckpointError, match=needle):
        load_best_agent(copy / "best_agent.pt")
    assert time.perf_counter() - start < 0.5


def test_a_checkpoint_declaring_more_than_its_weights_is_refused_and_resume_falls_back(run, tmp_path):
    """Regression: a checkpoint whose config raises max_units, its members' architecture with it, built those
    networks (2.45 GB, once for each checkpoint tried) before their weights were compared."""
    copy = copy_of(run, tmp_path)
    rd = RunDirectory(copy)
    newest, previous = rd.checkpoint_files()[:2]
    data = payload(newest)
    data["config"]["population"]["max_units"] = 65_536
    for member in data["searl"]["population"]:
        member["agent"]["arch"]["critic_2"].update(hidden_sizes=[4_000, 4_000], max_units=65_536)
    save_checkpoint(newest, data)
    start = time.perf_counter()
    with pytest.raises(CheckpointError, match="critic_2 weights: size mismatch for 'hidden.0.weight'"):
        SEARLEnv.load(newest)
    assert time.perf_counter() - start < 2.0
    env, used = load_latest(rd)
    assert used == previous
    env.close()


def edited_metadata(controller: Path, tmp_path: Path, edit) -> Path:
    copy = copy_of(controller, tmp_path)
    metadata = json.loads((copy / "policy.json").read_text())
    edit(metadata)
    (copy / "policy.json").write_text(json.dumps(metadata))
    return copy


@pytest.mark.parametrize(
    "edit, needle",
    [
        (lambda m: m.update(hidden_sizes=[4_096] * 2), r"'hidden.0.weight' is \[16, \d+\], policy.json declares \[40"),
        (lambda m: m.update(n_ops=10**6), r"weight 'out.weight' is \[5, 16\], policy.json declares \[1000000, 16\]"),
        (lambda m: m["layout"][0].update(shape=[10**6]), "layout entry .* must hold a key, per_run, a shape and"),
        (lambda m: m["layout"].append({**m["layout"][0], "key": "more"}), "weight 'hidden.0.weight' is"),
    ],
    ids=["hidden_sizes", "n_ops", "layout-shape", "layout-entry"],
)
def test_a_slot_policy_json_declaring_more_than_its_weights_is_refused_before_building(
    controller, tmp_path, edit, needle
):
    """Regression: policy.json's sizes built the network before the weights were compared: hidden_sizes reached
    5 GB, a layout or n_ops entry 25-256 GB. Now they are compared with policy.pt's tensors first (here sizes that
    the old code would build in some 100 MB)."""
    copy = edited_metadata(controller, tmp_path, edit)
    start = time.perf_counter()
    with pytest.raises(ValueError, match=needle) as refused:
        SlotPolicy.load(copy)
    assert time.perf_counter() - start < 0.5 and "\n" not in str(refused.value)
    assert str(copy) in str(refused.value)


def test_a_learned_policy_json_declaring_more_than_its_weights_is_refused_before_building(tmp_path):
    env = SEARLEnv(**SETTINGS)
    saved = LearnedMutationPolicy(env.observation_space, env.action_space, hidden_sizes=(8,), seed=0).save(
        tmp_path / "learned"
    )
    env.close()
    metadata = json.loads((saved / "policy.json").read_text())
    for edit, needle in [
        ({"n_slots": 10**5}, r"weight 'out.weight' is \[15, 8\], policy.json declares \[500000, 8\]"),
        ({"hidden_sizes": [8, 4_096]}, r"policy.json declares a weight 'hidden.1.weight' of \[4096, 8\] that it"),
        ({"obs_keys": [["fitness", [10**6]]]}, "obs_keys .* must be \\[key, shape\\] pairs"),
        ({"n_ops": "5"}, "n_ops is '5': must be an integer >= 1"),
    ]:
        (saved / "policy.json").write_text(json.dumps({**metadata, **edit}))
        start = time.perf_counter()
        with pytest.raises(ValueError, match=needle):
            LearnedMutationPolicy.load(saved)
        assert time.perf_counter() - start < 0.5


# ------------------------------------------------------------------------------------- 3. bounded reads, FIFOs
def test_policy_json_is_read_bounded_from_a_regular_file_only(controller, tmp_path):
    copy = copy_of(controller, tmp_path)
    with open(copy / "policy.json", "r+b") as f:
        f.truncate(17 * 2**20)  # sparse: 17 MiB
    with pytest.raises(ValueError, match="is 17,825,792 bytes: a saved controller's policy.json is a regular file"):
        SlotPolicy.load(copy)
    with pytest.raises(ValueError, match="is 17,825,792 bytes"):
        load_learned(None, copy)  # told apart from a SlotPolicy by the same bounded read


def fifo_config(run: Path, tmp_path: Path, controller: Path, which: str) -> Path:
    """A config.yaml whose controller_path names ``controller``, in which ``which`` is a FIFO."""
    (controller / which).unlink()
    os.mkfifo(controller / which)
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    cfg["experiment"].update(controller="learned", controller_path=str(controller), out=str(tmp_path / "out"))
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg))
    return tmp_path / "config.yaml"


@pytest.mark.parametrize("which", ["policy.pt", "policy.json"])
def test_a_fifo_as_a_controller_file_is_refused_not_a_hang(run, controller, tmp_path, which):
    """Regression: a FIFO as policy.pt or policy.json (also named by a config.yaml's controller_path) hung the
    reader forever. Now it is one line naming it, for the loaders and for ``run``."""
    copy = copy_of(controller, tmp_path)
    config = fifo_config(run, tmp_path, copy, which)
    outcome: list = []

    def load() -> None:
        try:
            SlotPolicy.load(copy)
        except ValueError as error:
            outcome.append(error)

    thread = threading.Thread(target=load, daemon=True)
    thread.start()
    thread.join(10)
    if thread.is_alive():  # the old code: blocked on the FIFO; let the thread end by opening the other side
        os.close(os.open(copy / which, os.O_WRONLY | os.O_NONBLOCK))
        pytest.fail(f"SlotPolicy.load blocked on a FIFO {which}")
    assert outcome and str(copy / which) in str(outcome[0]) and "is not a regular file" in str(outcome[0])
    line = one_line(cli("run", "--config", str(config), timeout=60))
    assert which in line and "is not a regular file" in line
    assert not (tmp_path / "out" / "checkpoints").exists()


# ------------------------------------------------------------------------------------ 4. one line, fall back
@pytest.mark.parametrize(
    "damage",
    [
        lambda e: e.pop("info"),
        lambda e: e["info"].pop("generation"),
        lambda e: e["info"].update(generation=10**6),
        lambda e: e["info"].update(records=[{"slot": 0}]),
        lambda e: e.update(controller=[1, 2]),
        lambda e: e.update(wall_time="soon"),
    ],
    ids=["no-info", "no-generation", "another-generation", "records", "controller", "wall-time"],
)
def test_a_tampered_checkpoint_extra_falls_back_to_the_previous_checkpoint(run, tmp_path, damage):
    """Regression: a checkpoint whose ``extra`` was tampered with was a KeyError traceback on ``resume``, with no
    fall back to the older intact checkpoints that a damaged checkpoint gets."""
    copy = copy_of(run, tmp_path)
    rd = RunDirectory(copy)
    newest, previous = rd.checkpoint_files()[:2]
    data = payload(newest)
    damage(data["extra"])
    save_checkpoint(newest, data)
    env, used = load_latest(rd, check=check_resumable)
    assert used == previous
    env.close()
    done = cli("resume", str(copy), "--budget", "1200", "--verbosity", "normal")
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    assert f"skipping checkpoint {newest}" in done.stderr and f"from {previous}" in done.stderr


def test_a_tampered_controller_state_falls_back_too(tmp_path):
    out = tmp_path / "bandit"
    done = cli("run", *RUN_ARGS, "--budget", "1000", "--controller", "bandit", "--out", str(out))
    assert done.returncode == 0, done.stderr
    newest, previous = RunDirectory(out).checkpoint_files()[:2]
    data = payload(newest)
    data["extra"]["controller"].pop("counts")
    save_checkpoint(newest, data)
    done = cli("resume", str(out), "--budget", "1200", "--verbosity", "normal")
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    assert "state of the 'bandit' controller does not load: KeyError" in done.stderr
    assert f"from {previous}" in done.stderr


def without_layout(directory: Path) -> None:
    metadata = json.loads((directory / "policy.json").read_text())
    (directory / "policy.json").write_text(json.dumps({k: v for k, v in metadata.items() if k != "layout"}))


def old_pickle(directory: Path) -> None:
    """A plain pickle of the weights as nested lists (not the zip archive torch.save writes)."""
    import pickle

    (directory / "policy.pt").write_bytes(pickle.dumps({"out.weight": [[0.0] * 16] * 5}))


def nan_weights(directory: Path) -> None:
    state = torch.load(directory / "policy.pt", weights_only=True)
    torch.save({k: v.fill_(math.nan) for k, v in state.items()}, directory / "policy.pt")


@pytest.mark.parametrize(
    "damage, needle",
    [
        (lambda d: (d / "policy.json").write_text("[1, 2]"), "policy.json holds a JSON list, not the object"),
        (without_layout, "policy.json: layout is missing"),
        (old_pickle, "policy.pt' is not an autorl-gym controller weights file: not the zip archive torch.save"),
        (nan_weights, "policy.pt holds non-finite weights"),
        (lambda d: torch.save([1, 2], d / "policy.pt"), "policy.pt is not a controller's weights"),
    ],
    ids=["json-list", "no-layout", "old-pickle", "nan-weights", "not-a-mapping"],
)
def test_a_damaged_controller_file_is_one_line_naming_it(run, controller, tmp_path, damage, needle):
    """Regression: a policy.json that is a JSON list or has no layout, or a policy.pt that is a plain pickle, were
    tracebacks; NaN weights failed only when the controller acted, in an error that did not name the file."""
    copy = copy_of(controller, tmp_path)
    damage(copy)
    with pytest.raises(ValueError, match=re.escape(needle)) as refused:
        load_learned(None, copy)
    assert "\n" not in str(refused.value) and str(copy) in str(refused.value)
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    cfg["experiment"].update(controller="learned", controller_path=str(copy), out=str(tmp_path / "out"))
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg))
    assert needle in one_line(cli("run", "--config", str(tmp_path / "config.yaml")))


def test_an_agent_of_non_finite_weights_is_refused_at_load(run, tmp_path):
    """Regression: load_agent and evaluate took a best_agent.pt of NaN weights (evaluate printed `nan +- nan`
    with exit status 0)."""
    copy = copy_of(run, tmp_path)
    data = payload(copy / "best_agent.pt")
    data["agent"]["weights"]["actor"]["out.weight"].fill_(math.nan)
    save_checkpoint(copy / "best_agent.pt", data)
    with pytest.raises(CheckpointError, match="weight 'actor.out.weight' is not finite: an agent of such"):
        load_agent(copy)
    line = one_line(cli("evaluate", str(copy), "--episodes", "1"))
    assert "is not finite" in line and "best_agent.pt" in line
