"""`lqgf solve`: summary, JSON object, and errors at the command line."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lqgf_opt import load_problem, solve

from conftest import EXAMPLES


def lqgf(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "lqgf_opt.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


def test_solve_json_object():
    out = lqgf("solve", str(EXAMPLES / "robot.json"), "--json")
    assert out.returncode == 0, out.stderr
    obj = json.loads(out.stdout)
    assert set(obj["cost"]) >= {"total", "lqr", "est", "forecast", "classical"}
    sol = solve(load_problem(EXAMPLES / "robot.json"))
    # JSON floats round-trip exactly (repr)
    assert obj["cost"]["total"] == sol.cost.total
    assert np.array(obj["P"]).shape == (51, 4, 4) and np.array(obj["K"]).shape == (50, 2, 4)
    assert np.array(obj["Sigma"]).shape == (51, 4, 4) and np.array(obj["L"]).shape == (51, 4, 4)
    assert len(obj["N0"]) == sol.forecast.K
    e = obj["N0"][17]
    assert (e["t"], e["tau"]) == (int(sol.forecast.t[17]), int(sol.forecast.tau[17]))
    assert_allclose(np.array(e["matrix"]), sol.N0[17], rtol=0, atol=0)  # exact round trip


def test_solve_summary_and_toml():
    out = lqgf("solve", str(EXAMPLES / "robot.toml"))
    assert out.returncode == 0, out.stderr
    assert "J* total" in out.stdout and "classical J (Eq. 12)" in out.stdout
    assert "N_0 of 240 portions" in out.stdout


@pytest.mark.parametrize(
    "content,fragment",
    [
        ('{"horizon": 0, "system": {}, "forecast": {}}', "system: missing required key(s)"),
        ('{"horizon": 2', "invalid JSON"),
        ('{"horizon": 2, "system": {"A": 1, "B": 1, "C": 1, "Q": 1, "R": 0, "X": 1, "V": 1},'
         ' "forecast": {"model": "none", "W": 1}}', "system.R[0]: must be positive definite"),
    ],
)
def test_errors_exit_2_without_traceback(tmp_path, content, fragment):
    path = tmp_path / "p.json"
    path.write_text(content)
    out = lqgf("solve", str(path))
    assert out.returncode == 2
    assert out.stdout == ""
    assert fragment in out.stderr and out.stderr.startswith("lqgf: error:")
    assert "Traceback" not in out.stderr


def test_usage_errors():
    out = lqgf("solve")
    assert out.returncode == 2 and "Traceback" not in out.stderr
    out = lqgf("frobnicate")
    assert out.returncode == 2
    out = lqgf("solve", "/nonexistent/p.json")
    assert out.returncode == 2 and "cannot read file" in out.stderr


def test_impossible_size_is_a_clean_error(tmp_path):
    path = tmp_path / "huge.json"
    path.write_text('{"horizon": 1000000000000, "system": {"A": 1, "B": 1, "C": 1, "Q": 1, "R": 1, "X": 1, "V": 1},'
                    ' "forecast": {"model": "none", "W": 1}}')
    out = lqgf("solve", str(path))
    assert out.returncode == 2 and "out of memory" in out.stderr and "Traceback" not in out.stderr
