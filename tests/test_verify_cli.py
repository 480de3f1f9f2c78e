"""``lqgf verify``: table, JSON, exit status."""

from __future__ import annotations

import json
import sys
from dataclasses import replace

import numpy as np
import pytest

from conftest import EXAMPLES
from lqgf_opt import load_problem, solve
from lqgf_opt.cli import main

SCALAR = str(EXAMPLES / "scalar_R1.json")


def test_verify_table_passes(capsys):
    assert main(["verify", SCALAR]) == 0
    out = capsys.readouterr().out
    assert "ALL CHECKS PASSED" in out
    assert "FAIL" not in out
    for label in ("cvxpy/clarabel", "casadi/clarabel", "casadi/piqp"):
        assert label in out
    assert out.count("PASS  ") >= 20


def test_verify_json(capsys):
    assert main(["verify", str(EXAMPLES / "scalar_R100.json"), "--backend", "casadi", "--json"]) == 0
    obj = json.loads(capsys.readouterr().out)
    J = solve(load_problem(EXAMPLES / "scalar_R100.json")).cost.total
    assert obj["closed_form_cost"] == pytest.approx(J, rel=1e-15)  # the same float via JSON
    assert [(p["backend"], p["solver"]) for p in obj["programs"]] == [("casadi", "clarabel"),
                                                                      ("casadi", "piqp")]
    for p in obj["programs"]:
        assert {"backend", "solver", "cost", "status", "build_s", "solve_s"} <= set(p)
    assert all({"name", "value", "tolerance", "passed"} <= set(c) for c in obj["checks"])
    assert all(c["passed"] for c in obj["checks"])


def test_verify_exits_nonzero_on_a_wrong_closed_form(capsys, monkeypatch):
    import lqgf_opt.verify.crosscheck as cc

    def wrong_solve(problem):
        sol = solve(problem)
        K = np.array(sol.K)
        K[5] *= 1.001
        return replace(sol, K=K)

    monkeypatch.setattr(cc, "solve", wrong_solve)   # the Python-level hook
    assert main(["verify", SCALAR, "--backend", "cvxpy"]) == 1
    out = capsys.readouterr().out
    assert "FAIL  law: cvxpy/clarabel" in out and "\nFAIL: " in out
    assert main(["verify", SCALAR, "--backend", "cvxpy", "--json"]) == 1
    obj = json.loads(capsys.readouterr().out)
    assert obj["passed"] is False
    assert any(not c["passed"] and c["name"].startswith("law: ") for c in obj["checks"])


def test_verify_bad_input_exits_2(capsys, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"horizon": 3}')
    assert main(["verify", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lqgf: error: ") and "Traceback" not in err
    assert main(["verify", SCALAR, "--backend", "mosek"]) == 2
    assert "backend" in capsys.readouterr().err


def test_verify_missing_dependency_exits_2(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "casadi", None)
    assert main(["verify", SCALAR, "--backend", "casadi"]) == 2
    assert "pip install 'lqgf-opt[casadi]'" in capsys.readouterr().err
