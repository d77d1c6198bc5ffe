"""The controller benchmark's files, as a hostile user or a kill leaves them: ``runs.jsonl`` and ``spec.json``
are checked line by line, read bounded from regular files only, never followed through a link, and one process
holds a benchmark directory."""

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from autorl_gym.app.benchmark import BenchmarkDirectoryError, benchmark, read_runs, run_benchmark, spec_digest
from autorl_gym.app.cli import main
from autorl_gym.app.run_directory import RunFileError
from tests.test_benchmark import TINY_SPEC

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A benchmark directory of uniform and noop on TINY_SPEC (5 lines: random, then two seeds of each)."""
    out = tmp_path_factory.mktemp("made") / "bench"
    run_benchmark(["uniform", "noop"], out, TINY_SPEC, progress=False)
    return out


def copy(made, tmp_path) -> Path:
    out = tmp_path / "bench"
    shutil.copytree(made, out, ignore=shutil.ignore_patterns(".lock"))
    return out


def lines(out: Path) -> list[str]:
    return (out / "runs.jsonl").read_text().splitlines()


def edited(line: str, **changes) -> str:
    return json.dumps({**json.loads(line), **changes})


def test_every_line_records_the_spec_it_was_run_under(made):
    runs = read_runs(made)
    assert len(runs) == 5 and {r["spec"] for r in runs} == {spec_digest(TINY_SPEC)}
    assert spec_digest(dataclasses.replace(TINY_SPEC, settings={**TINY_SPEC.settings, "budget": 2400})) != (
        spec_digest(TINY_SPEC)
    )


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda ls: [ls[0], edited(ls[1], final=float("nan")), *ls[2:]], "line 2 has final nan: not a finite number"),
        (lambda ls: [ls[0], edited(ls[1], final=float("inf")), *ls[2:]], "line 2 has final inf: not a finite number"),
        (lambda ls: [ls[0], edited(ls[1], anytime=float("nan")), *ls[2:]], "line 2 has anytime nan: not a finite"),
        (lambda ls: [*ls, edited(ls[1], final=1e6)], r"line 6 repeats the run of line 2 \(\('uniform', "),
        (lambda ls: [ls[0], ls[1][:-1] + ', "final": 1000000.0}', *ls[2:]], "line 2 repeats the key 'final'"),
        (lambda ls: [ls[0], edited(ls[1], seed=1.9), *ls[2:]], "line 2 has seed 1.9: not an integer"),
        (lambda ls: [ls[0], edited(ls[1], seed=True), *ls[2:]], "line 2 has seed True: not an integer"),
        (lambda ls: [ls[0], ls[1].replace('"seed": 0', '"seed": Infinity'), *ls[2:]], "line 2 has seed inf"),
        (lambda ls: [ls[0], json.dumps({k: v for k, v in json.loads(ls[1]).items() if k != "seed"})], "no 'seed'"),
        (lambda ls: [ls[0], '{"torn', *ls[1:]], r"line 2 is not JSON \("),
        (lambda ls: [ls[0], "[1, 2]", *ls[1:]], "line 2 is a JSON list, not a run"),
        (lambda ls: [ls[0], edited(ls[1], curve=[[0, "x"]]), *ls[2:]], "line 2 has a curve that is not a list"),
        (lambda ls: [ls[0], edited(ls[1], spec="0123456789abcdef"), *ls[2:]], "line 2 is a run of another"),
    ],
    ids=[
        "nan-final",
        "infinite-final",
        "nan-anytime",
        "appended-duplicate-run",
        "duplicate-json-key",
        "fractional-seed",
        "boolean-seed",
        "infinite-seed",
        "no-seed",
        "bad-line-in-the-middle",
        "not-an-object",
        "bad-curve",
        "another-specs-digest",
    ],
)
def test_a_runs_line_that_is_not_one_finite_run_of_this_spec_is_refused_naming_the_file_and_line(
    made, tmp_path, edit, message
):
    """Regression: a NaN final made every score NaN; an appended duplicate line, a duplicate key or seed 10.9
    replaced a run (uniform IQM 14.0 instead of 0.97); a line without a seed or with Infinity was a traceback."""
    out = copy(made, tmp_path)
    (out / "runs.jsonl").write_text("\n".join(edit(lines(out))) + "\n")
    before = (out / "runs.jsonl").read_bytes()
    with pytest.raises(RunFileError, match=message) as refused:
        run_benchmark(["uniform", "noop"], out, TINY_SPEC, progress=False)
    assert str(out / "runs.jsonl") in str(refused.value) and "\n" not in str(refused.value)
    assert (out / "runs.jsonl").read_bytes() == before  # nothing run, nothing appended


@pytest.mark.parametrize("line", ['"final": 1.0}', '"seed": Infinity, "final": 1.0}'], ids=["no-seed", "infinity"])
def test_the_bench_command_refuses_a_bad_runs_line_in_one_line(tmp_path, line):
    out = tmp_path / "bench"
    out.mkdir()
    good = {"controller": "random", "task": "Pendulum-v1", "seed": 0, "final": -1e5}
    (out / "runs.jsonl").write_text(
        json.dumps(good) + '\n{"controller": "uniform", "task": "Pendulum-v1", ' + line + "\n"
    )
    args = ["bench-controllers", "noop", "--out", str(out), "--seeds", "1", "--budget", "1200", "--tasks"]
    result = CliRunner().invoke(main, [*args, "Pendulum-v1", "--reps", "100", "--no-plots"])
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit), result.output  # no traceback
    assert result.output.strip().splitlines() == [result.output.strip()]
    assert f"RunFileError: '{out / 'runs.jsonl'}' line 2 has" in result.output


def test_with_spec_json_gone_a_rerun_at_another_budget_is_refused(made, tmp_path):
    """Regression: with spec.json deleted, a rerun at another budget reused the old runs as its own."""
    out = copy(made, tmp_path)
    (out / "spec.json").unlink()
    longer = dataclasses.replace(TINY_SPEC, settings={**TINY_SPEC.settings, "budget": 2400})
    with pytest.raises(RunFileError, match=r"line 1 is a run of another benchmark spec .*use a new directory"):
        run_benchmark(["uniform", "noop"], out, longer, progress=False)
    assert not (out / "spec.json").exists()
    again = run_benchmark(["uniform", "noop"], out, TINY_SPEC, progress=False)  # its own spec: nothing to run
    assert len(again) == 5 and json.loads((out / "spec.json").read_text()) == TINY_SPEC.as_dict()


def test_a_torn_last_line_is_dropped_and_rewritten_cleanly_on_the_next_run(made, tmp_path):
    """Regression: a kill mid-append left a torn last line; the next run appended onto it, which lost both runs
    and made the rerun after it fail. Now the torn line is cut off before anything is appended."""
    out = copy(made, tmp_path)
    whole = (out / "runs.jsonl").read_text()
    last = whole.splitlines()[-1]
    for torn in (last[: len(last) // 2], last):  # cut mid-line, and just before its newline
        (out / "runs.jsonl").write_text(whole[: -len(last) - 1] + torn)
        assert len(read_runs(out)) == 4  # the torn line is not a run
        runs = run_benchmark(["uniform", "noop"], out, TINY_SPEC, progress=False)  # runs the torn one again
        text = (out / "runs.jsonl").read_text()
        assert len(runs) == 5 and text.endswith("\n") and len(text.splitlines()) == 5
        assert text.startswith(whole[: -len(last) - 1]) and json.loads(text.splitlines()[-1])["spec"]
        assert sorted((r["controller"], r["seed"]) for r in runs) == sorted(
            (r["controller"], r["seed"]) for r in read_runs(made)
        )


class SlowToStart:
    """A controller that takes long to build (holds its benchmark directory meanwhile)."""

    def __init__(self, env, seed):
        time.sleep(120)

    def __call__(self, observation, info):
        raise AssertionError("never reached")


def test_a_second_process_on_one_benchmark_directory_is_refused_in_one_line(tmp_path):
    """Regression: two processes on one --out both ran the same jobs and appended them twice."""
    out = tmp_path / "bench"
    code = (
        "from autorl_gym.app.benchmark import run_benchmark; from tests.test_benchmark import TINY_SPEC; "
        "from tests.test_benchmark_files import SlowToStart; "
        f"run_benchmark({{'slow': SlowToStart}}, {str(out)!r}, TINY_SPEC, progress=False)"
    )
    first = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT)
    try:
        deadline = time.monotonic() + 120
        while not ((out / "runs.jsonl").is_file() and (out / "runs.jsonl").read_text().endswith("\n")):
            assert first.poll() is None and time.monotonic() < deadline
            time.sleep(0.2)
        before = (out / "runs.jsonl").read_text()  # the random policy's line; now it waits in SlowToStart
        with pytest.raises(BenchmarkDirectoryError, match=rf"is in use by process {first.pid} on "):
            run_benchmark(["noop"], out, TINY_SPEC, progress=False)
        args = ["bench-controllers", "noop", "--out", str(out), "--seeds", "1", "--no-plots"]
        result = CliRunner().invoke(main, args)
        assert result.exit_code == 1 and isinstance(result.exception, SystemExit), result.output
        assert len(result.output.strip().splitlines()) == 1 and f"in use by process {first.pid}" in result.output
        assert (out / "runs.jsonl").read_text() == before
    finally:
        first.kill()
        first.wait()
    runs = run_benchmark(["noop"], out, TINY_SPEC, progress=False)  # the lock died with its process
    assert sorted(r["controller"] for r in runs) == ["noop", "noop", "random"]


@pytest.mark.parametrize("name", ["runs.jsonl", "spec.json", "report.md", "report.json", "plots"])
def test_a_linked_benchmark_file_is_refused_and_its_target_untouched(made, tmp_path, name):
    """Regression: runs.jsonl was appended through a symbolic link (and spec.json, the reports and the figures
    written through one)."""
    out = copy(made, tmp_path)
    target = tmp_path / "elsewhere"
    if (out / name).exists():
        os.replace(out / name, target)
    elif name == "plots":
        target.mkdir()  # the user's folder
    else:
        target.write_text("the user's file\n")
    before = target.read_bytes() if target.is_file() else sorted(os.listdir(target))
    (out / name).symlink_to(target)
    with pytest.raises(BenchmarkDirectoryError, match=f"{name}' is a symbolic link"):
        benchmark(["noop"], out, TINY_SPEC, reps=100, progress=False)
    assert (target.read_bytes() if target.is_file() else sorted(os.listdir(target))) == before
    (out / name).unlink()
    (out / name).symlink_to(tmp_path / "dangling")
    with pytest.raises(BenchmarkDirectoryError, match="is a symbolic link"):
        benchmark(["noop"], out, TINY_SPEC, reps=100, progress=False)
    assert not (tmp_path / "dangling").exists()


def test_a_linked_figure_is_refused_and_never_written_through(made, tmp_path):
    out = copy(made, tmp_path)
    (out / "plots").mkdir()
    target = tmp_path / "figure.png"
    target.write_bytes(b"the user's figure")
    (out / "plots" / "operators_uniform.png").symlink_to(target)
    with pytest.raises(BenchmarkDirectoryError, match="operators_uniform.png' is a symbolic link"):
        benchmark(["noop"], out, TINY_SPEC, reps=100, progress=False)
    assert target.read_bytes() == b"the user's figure"


@pytest.mark.timeout(60)  # before the fix, a FIFO hung the benchmark forever
@pytest.mark.parametrize("name", ["runs.jsonl", "spec.json"])
def test_a_fifo_as_a_benchmark_file_is_refused_at_once(tmp_path, name):
    out = tmp_path / "bench"
    out.mkdir()
    os.mkfifo(out / name)
    with pytest.raises(RunFileError, match=f"{name}' is not a regular file: a run's {name} is a regular file"):
        run_benchmark(["noop"], out, TINY_SPEC, progress=False)
    if name == "runs.jsonl":
        with pytest.raises(RunFileError, match="is not a regular file"):
            read_runs(out)


def test_a_runs_file_larger_than_a_log_is_refused_before_it_is_read(tmp_path):
    out = tmp_path / "bench"
    out.mkdir()
    with open(out / "runs.jsonl", "wb") as f:  # sparse: costs no disk
        f.truncate(257 * 2**20)
    with pytest.raises(RunFileError, match=r"is 269,484,032 bytes: a run's runs.jsonl is a regular file of at most"):
        read_runs(out)


def test_a_run_whose_score_is_not_finite_is_never_recorded(tmp_path, monkeypatch):
    """A run whose every validation failed (its task raised) stops the benchmark with one line, not a line in
    runs.jsonl that every later read refuses."""
    from autorl_gym.app.benchmark import runner

    def failed(*args, **kwargs):
        return {"controller": "uniform", "task": "Pendulum-v1", "seed": 0, "final": float("-inf"), "anytime": 0.0}

    monkeypatch.setattr(runner, "run_one", failed)
    with pytest.raises(ValueError, match="the run of 'uniform' on Pendulum-v1 with seed 0 has final -inf: not a"):
        run_benchmark(["uniform"], tmp_path, TINY_SPEC, progress=False)
    assert [r["controller"] for r in read_runs(tmp_path)] == ["random"]
