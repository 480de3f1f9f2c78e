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


# ---------------------------------------------------------------- options
@pytest.mark.parametrize("argv, needle", [
    (["--tol", "law"], "NAME=VALUE"),
    (["--tol", "law=abc"], "not a number"),
    (["--tol", "speed=1e-3"], "unknown"),
    (["--tol", "law=-1"], "positive"),
    (["--tol", "law=nan"], "positive"),
    (["--tol", "cost=0"], "positive"),
    (["--solver", "gurobi"], "qp_solver"),
    (["--solver", "superscs"], "refused"),
    (["--backend", "cvxpy", "--solver", "piqp"], "cannot solve"),
    (["--backend", "cvxpy,mosek"], "backend"),
    (["--solver", "clarabel,piqp", "--qp-solver", "osqp"], "one of them"),
])
def test_verify_bad_options_exit_2(argv, needle, capsys):
    assert main(["verify", SCALAR, *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lqgf: error: ") and needle in err and "Traceback" not in err


def test_verify_tol_and_solver_selection(capsys):
    argv = ["verify", SCALAR, "--backend", "casadi", "--solver", "piqp", "--tol", "law=2e-6",
            "--tol", "cost=3e-8", "--json"]
    assert main(argv) == 0
    obj = json.loads(capsys.readouterr().out)
    assert [(p["backend"], p["solver"]) for p in obj["programs"]] == [("casadi", "piqp")]
    assert obj["tolerances"]["law"] == 2e-6 and obj["tolerances"]["cost"] == 3e-8
    law = [c for c in obj["checks"] if c["name"].startswith("law: ")]
    assert law and all(c["tolerance"] == 2e-6 for c in law)
    assert obj["verdict"] == "verified" and obj["exit_status"] == 0


def test_verify_exit_3_on_an_inaccurate_solver_alone(capsys, monkeypatch):
    import lqgf_opt.verify.crosscheck as cc

    orig = cc._solve_route

    def route(backend, solver, st, *a, **kw):
        res = orig(backend, solver, st, *a, **kw)
        if solver == "piqp" and st.forecast.K:
            res = replace(res, cost=res.cost * (1 + 1e-6))   # PIQP's J off, the law untouched
        return res

    monkeypatch.setattr(cc, "_solve_route", route)
    assert main(["verify", SCALAR]) == 3
    out = capsys.readouterr().out
    assert "SOLVER FAILURE" in out and "casadi/piqp is inaccurate" in out
    assert "FAIL  cost: casadi/piqp" in out


def test_verify_refuses_a_program_that_does_not_fit(capsys, tmp_path):
    # issue 8 item 2: T = 2000 of the mass-spring-damper once grew past 23 GB
    prob = {"horizon": 2000,
            "system": {"A": [[0.995037, 0.098842], [-0.098842, 0.975269]], "B": [[0.004963], [0.098842]],
                       "C": [[1, 0]], "Q": [[1, 0], [0, 0.1]], "R": 0.1, "X": [[0.1, 0], [0, 0.1]], "V": 0.01},
            "forecast": {"model": "window", "W": [[0.001, 0], [0, 0.01]], "H": 5, "gamma": 0.7, "alpha": 0.8}}
    path = tmp_path / "msd2000.json"
    path.write_text(json.dumps(prob))
    assert main(["verify", str(path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "too large" in err and "largest horizon" in err and "--force" in err
