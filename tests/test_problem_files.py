"""Problem files: the shipped examples, JSON/TOML parity, malformed files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lqgf_opt import ProblemFileError, load_problem, solve

from conftest import EXAMPLES


def test_examples_load_and_match_the_paper():
    robot = load_problem(EXAMPLES / "robot.json")
    s = robot.system
    assert (s.T, s.n, s.m, s.k) == (50, 4, 2, 4)
    A = np.eye(4)
    A[0, 2] = A[1, 3] = 0.2  # Eq. 26
    assert np.array_equal(s.A[0], A)
    assert np.array_equal(s.B[0], np.array([[0, 0], [0, 0], [0.2, 0], [0, 0.2]]))
    assert np.array_equal(s.C[0], np.eye(4)) and np.array_equal(s.X, np.eye(4))
    assert robot.forecast.params["H"] == 5
    assert np.array_equal(robot.forecast.total[0], np.array(
        [[1, .5, .2, .2], [.5, 1, .2, .2], [.2, .2, 1, .5], [.2, .2, .5, 1]]))  # Eq. 28
    for R in (1, 100):
        sc = load_problem(EXAMPLES / f"scalar_R{R}.json").system
        assert sc.T == 20 and sc.R[0, 0, 0] == R and sc.n == 1


def test_toml_and_json_agree():
    a = solve(load_problem(EXAMPLES / "robot.json"))
    b = solve(load_problem(EXAMPLES / "robot.toml"))
    assert a.cost.total == b.cost.total and np.array_equal(a.N0, b.N0)


def test_time_varying_and_explicit_file(tmp_path):
    data = {
        "horizon": 3,
        "system": {"A": [[[1.0]], [[0.9]], [[1.1]]], "B": 1, "C": [[[1]], [[1]], [[2]], [[1]]],
                   "Q": 1, "R": [[[1]], [[2]], [[3]]], "X": 1, "V": 0.5, "QT": 4},
        "forecast": {"model": "explicit", "unforecast": [[[0.5]], [[0.2]], [[0.0]]],
                     "portions": [{"t": 1, "tau": 0, "cov": [[0.3]]}, {"t": 2, "tau": 2, "cov": 1.0}]},
    }
    path = tmp_path / "tv.json"
    path.write_text(json.dumps(data))
    p = load_problem(path)
    assert p.system.A[1, 0, 0] == 0.9 and p.system.C[2, 0, 0] == 2 and p.system.QT[0, 0] == 4
    assert p.forecast.K == 2 and p.forecast.index(2, 2) == 1
    toml = tmp_path / "tv.toml"
    toml.write_text(
        'horizon = 3\n[system]\nA = 1\nB = 1\nC = 1\nQ = 1\nR = 1\nX = 1\nV = 1\n'
        '[forecast]\nmodel = "explicit"\nunforecast = 0.5\n'
        '[[forecast.portions]]\nt = 1\ntau = 0\ncov = [[0.3]]\n'
    )
    assert load_problem(toml).forecast.K == 1


@pytest.mark.parametrize(
    "name,content,fragment",
    [
        ("bad.json", '{"horizon": 3, "system": ', "invalid JSON at line 1"),
        ("bad.toml", 'horizon = = 3', "invalid TOML"),
        ("bad.yaml", "horizon: 3", "unsupported file type '.yaml'"),
        ("nan.json", '{"horizon": 2, "system": {"A": NaN, "B": 1, "C": 1, "Q": 1, "R": 1, "X": 1, "V": 1},'
                     ' "forecast": {"model": "none", "W": 1}}', "system.A: entry (0, 0) is not finite"),
        ("list.json", "[1, 2]", "problem: expected a table"),
        ("empty.json", "", "invalid JSON"),
    ],
)
def test_malformed_files(tmp_path, name, content, fragment):
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(ValueError) as info:  # every one is a ValueError subclass
        load_problem(path)
    assert fragment in str(info.value)


def test_binary_and_missing_files(tmp_path):
    path = tmp_path / "bin.json"
    path.write_bytes(b"\xff\xfe\x00\x01")
    with pytest.raises(ProblemFileError, match="not UTF-8"):
        load_problem(path)
    with pytest.raises(ProblemFileError, match="cannot read file"):
        load_problem(tmp_path / "missing.json")


def test_time_varying_example_verifies():
    """The shipped time-varying example (beyond the paper) passes the independent cross-check."""
    from lqgf_opt.verify.crosscheck import verify

    prob = load_problem(EXAMPLES / "time_varying.json")
    assert not prob.system.is_time_invariant and prob.forecast.model == "explicit"
    assert np.any(prob.system.V == 0) and prob.system.QT[0, 0] == 10.0
    rep = verify(prob, "cvxpy")
    assert rep.passed, rep.table()
