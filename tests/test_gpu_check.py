"""benchmarks/speed/gpu_check.py, the GPU path's one prepared check: its refusal without a GPU and its parts (CPU)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from autorl_gym.algorithms.td3 import kernels

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "speed" / "gpu_check.py"


@pytest.fixture
def gpu_check(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks" / "speed"))
    import gpu_check

    return gpu_check


def test_without_a_gpu_it_refuses_in_one_line_before_any_work(tmp_path, gpu_check):
    out = tmp_path / "table.md"
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": ""}  # no GPU visible, even on a machine with one
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--out", str(out)], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert done.returncode == 2
    assert done.stdout.splitlines() == [gpu_check.REFUSAL]
    assert done.stderr == ""
    assert not out.exists() and list(tmp_path.iterdir()) == []  # nothing written, no test or timing ran


def test_the_cuda_tests_are_found_by_their_source(tmp_path, gpu_check):
    tests = tmp_path / "tests"
    tests.mkdir()
    (tests / "test_a.py").write_text(
        "import pytest\n\n\n"
        "def test_plain():\n    assert True\n\n\n"
        "def test_device():\n    assert 'CUDA'\n\n\n"
        "@pytest.mark.parametrize('device', ['cuda'])\ndef test_marked(device):\n    assert device\n\n\n"
        "def helper_cuda():\n    pass\n"
    )
    (tests / "test_b.py").write_text('"""The CUDA path."""\n\n\ndef test_any():\n    assert True\n')
    (tests / "helpers.py").write_text("def test_cuda():\n    pass\n")  # not a test file
    assert gpu_check.cuda_test_ids(tests) == [
        "tests/test_a.py::test_device",
        "tests/test_a.py::test_marked",
        "tests/test_b.py::test_any",
    ]
    assert "tests/test_graphs.py::test_tf32_is_scoped_to_cuda_phases" in gpu_check.cuda_test_ids(ROOT / "tests")


@pytest.mark.parametrize(
    "output, counts",
    [
        ("..F\nFAILED tests/test_a.py::test_x - assert 0\n1 failed, 2 passed in 0.50s\n", {"failed": 1, "passed": 2}),
        ("33 passed, 1 skipped, 2 errors in 10.0s", {"passed": 33, "skipped": 1, "error": 2}),
        ("1 error in 0.1s", {"error": 1}),
        ("no tests ran in 0.01s", {}),
        ("", {}),
    ],
)
def test_pytest_counts_read_the_last_summary_line(gpu_check, output, counts):
    assert gpu_check.pytest_counts(output) == counts


def test_the_table_names_the_setup_and_keeps_one_row_per_result(gpu_check):
    page = gpu_check.markdown_table(
        {"card": "NVIDIA H100", "torch": "2.13"}, [("run", "HalfCheetah-v5", "1,234 interactions/s"), ("a", "b|c", "d")]
    )
    assert page.splitlines() == [
        "- card: NVIDIA H100",
        "- torch: 2.13",
        "",
        "| step | what | result |",
        "|---|---|---|",
        "| run | HalfCheetah-v5 | 1,234 interactions/s |",
        "| a | b/c | d |",  # a cell's bar would split the row
    ]


@pytest.mark.skipif(kernels.find_cxx_compiler() is None, reason="the fused kernels need a C++ compiler")
def test_the_device_check_and_the_timed_steps_run_on_the_cpu(gpu_check, monkeypatch):
    """What the script runs on a GPU, on the CPU at tiny sizes (no GPU needed): the on-device equivalence check
    passes (graphs run eagerly here), every backend gives a rate and a share, a backend that cannot start fails
    in its own row only, and a short run counts interactions."""
    cpu = torch.device("cpu")
    assert gpu_check.device_equivalence(cpu, steps=4)[0] == "pass"
    rows = gpu_check.time_updates({"tiny": (2, [16])}, cpu, {"gpu": 4, "cpu": 4}, 1, {"gpu": 10.0, "cpu": 10.0})
    assert [row[1].split(" (")[0] for row in rows] == ["stacked, CUDA graphs", "stacked, eager", "fused"]
    assert all(rate > 0 and share > 0 for _, _, rate, share in rows)

    def no_compiler(cfg):
        raise RuntimeError("the fused backend needs a C++ compiler\nsecond line")

    monkeypatch.setattr(gpu_check, "FusedTrainer", no_compiler)
    rows = gpu_check.time_updates({"tiny": (2, [16])}, cpu, {"gpu": 4, "cpu": 4}, 1, {"gpu": 10.0, "cpu": 10.0})
    assert rows[2][2] == "FAIL: the fused backend needs a C++ compiler" and rows[0][2] > 0
    rate, interactions, train_share = gpu_check.searl_run("cpu", 1500, population=3, task="Pendulum-v1")
    assert rate > 0 and interactions >= 1500 and 0 < train_share < 1


def test_on_a_gpu_every_step_makes_rows_of_one_table_and_a_failed_step_sets_the_exit_code(
    gpu_check, monkeypatch, tmp_path, capsys
):
    """main() on a (stand-in) GPU, its steps replaced by canned results: the table names the card and versions,
    holds every step's rows, is printed and written; a step that raises is one FAIL row and the exit code is 1."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda device: "Stand-in GPU")
    monkeypatch.setattr(gpu_check, "run_cuda_tests", lambda timeout_s: ("pass", "33 passed of 12 test functions"))
    monkeypatch.setattr(gpu_check, "device_equivalence", lambda device: ("pass", "graphed - eager 0.0e+00"))
    monkeypatch.setattr(gpu_check, "device_matmul_gflops", lambda device, size, repeats: 50_000.0)
    monkeypatch.setattr(gpu_check, "matmul_gflops", lambda repeats: 1_000.0)
    monkeypatch.setattr(
        gpu_check, "time_updates", lambda *args: [("N=4, [32]", "stacked, eager (GPU)", 12_345.0, 0.015)]
    )
    monkeypatch.setattr(gpu_check, "searl_run", lambda device, budget: (2_000.0, budget, 0.6))
    out = tmp_path / "table.md"
    assert gpu_check.main(["--quick", "--out", str(out)]) == 0
    page = out.read_text(encoding="utf-8")
    assert page in capsys.readouterr().out
    assert "- card: Stand-in GPU" in page and f"- torch: {torch.__version__}" in page and "- CUDA: " in page
    assert "| updates | N=4, [32], stacked, eager (GPU) | 12,345 member-updates/s, 1.5 % of peak |" in page
    assert "| run | HalfCheetah-v5, 20 members, 40,000 interactions | 2,000 interactions/s (60 % training) |" in page
    assert "| tests | pytest, the tests that mention CUDA | pass - 33 passed of 12 test functions |" in page

    def out_of_memory(device, budget):
        raise torch.cuda.OutOfMemoryError("CUDA out of memory")

    monkeypatch.setattr(gpu_check, "searl_run", out_of_memory)
    assert gpu_check.main(["--quick", "--out", str(out)]) == 1
    page = out.read_text(encoding="utf-8")
    assert (
        "| run | HalfCheetah-v5, 20 members, 40,000 interactions | FAIL: OutOfMemoryError: CUDA out of memory |" in page
    )
    assert "12,345 member-updates/s" in page  # the other steps' numbers are kept
