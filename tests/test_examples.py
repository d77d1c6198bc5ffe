"""The examples a new user runs first still run (tiny settings)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_run_searl_reports_the_best_validated_agent():
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / "run_searl.py"), "--budget", "1200", "--population-size", "2",
         "--hidden-sizes", "8", "--min-eval-steps", "50", "--test-episodes", "1"],
        capture_output=True, text=True, timeout=300, check=True,
    )  # fmt: skip
    lines = result.stdout.splitlines()
    tests = [float(line.split("elite test")[1].split()[0]) for line in lines if "elite test" in line]
    assert len(tests) >= 2  # the start and at least one generation, each validated
    best = [line for line in lines if line.startswith("best validated agent")]
    assert len(best) == 1 and f"{max(tests):.1f}" in best[0]  # the best of the validations, not the last elite
