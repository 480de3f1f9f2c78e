"""The verification campaign: seeded instances, coverage, the report, and saved failures."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("cvxpy")

from lqgf_opt import ValidationError, load_problem, parse_problem, solve  # noqa: E402
from lqgf_opt.cli import main  # noqa: E402
from lqgf_opt.sweep import read_results  # noqa: E402
from lqgf_opt.sweep.campaign import _perturb, run_campaign  # noqa: E402
from lqgf_opt.sweep.instances import MODELS, features, make_instance  # noqa: E402
from lqgf_opt.sweep.spec import problem_hash  # noqa: E402
from lqgf_opt.verify import verify  # noqa: E402


def test_instances_are_seeded_and_independent_of_the_count():
    a, b = make_instance(7, 5), make_instance(7, 5)
    assert a == b and problem_hash(a) == problem_hash(b)
    assert problem_hash(make_instance(7, 6)) != problem_hash(a)
    assert problem_hash(make_instance(8, 5)) != problem_hash(a)
    assert make_instance(7, 5, max_T=12) == a and parse_problem(a).system.T <= 12


def test_instances_cover_every_feature():
    seen: dict = {}
    for i in range(48):
        d = make_instance(11, i, max_T=6)
        f = features(parse_problem(d), d)
        for key, val in f.items():
            seen.setdefault(key, set()).add(val)
    assert seen["model"] == set(MODELS)
    assert seen["V"] == {"regular", "singular", "partial"}
    for key in ("time_varying", "Q_singular", "X_singular", "tW_zero", "rank_deficient"):
        assert seen[key] == {True, False}, key
    assert max(seen["T"]) <= 6 and min(seen["T"]) >= 2


def test_campaign_with_injected_error_saves_reproducing_failures(tmp_path, capsys):
    out = tmp_path / "camp"
    rc = main(["campaign", "--instances", "8", "--seed", "5", "--out", str(out), "--max-T", "6",
               "--backend", "cvxpy", "--workers", "2", "--inject-error", "1e-6", "--no-progress"])
    text = capsys.readouterr().out
    assert rc == 1
    assert "4 passed, 4 failed" in text and "histogram" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["instances"] == 8 and summary["injected"] == 4
    assert sorted(f["instance"] for f in summary["failures"]) == [0, 2, 4, 6]
    # the injected relative error 1e-6 is what the worst cost agreement reports; the rest agree
    worst = summary["worst"]["verify_cost"]
    assert worst["value"] == pytest.approx(1e-6, rel=1e-3)  # 1e-6 perturbation vs <= 1e-10 solver error
    assert worst["uninjected"] < 1e-8 and summary["worst"]["verify_law"]["uninjected"] < 1e-6
    assert (out / "REPORT.md").read_text().startswith("# Verification campaign")
    assert (out / "agreement.png").stat().st_size > 1000
    rows = {r["point"]: r for r in read_results(out / "results").to_pylist()}
    for f in summary["failures"]:
        path = out / f["file"]
        data = json.loads(path.read_text())
        assert problem_hash(data) == rows[f["instance"]]["problem_hash"]  # the same instance, bit for bit
        problem = load_problem(path)
        sol = solve(problem)
        assert sol.cost.total == rows[f["instance"]]["cost_total"]
        assert not verify(problem, "cvxpy", solution=_perturb(sol, "cost", 1e-6)).passed
        assert verify(problem, "cvxpy").passed  # what failed was the injected error
    # resuming computes nothing; another campaign in the same folder is refused
    rep = run_campaign(8, 5, out, max_T=6, backend="cvxpy", workers=1, progress=False, inject=1e-6)
    assert rep.run.computed == 0 and rep.summary["failed"] == 4
    with pytest.raises(ValidationError, match="the spec changed"):
        run_campaign(8, 6, out, max_T=6, backend="cvxpy", workers=1, progress=False)


def test_law_injection_fails_the_law_check(tmp_path):
    rep = run_campaign(2, 9, tmp_path / "c", max_T=5, backend="cvxpy", workers=1, progress=False,
                       inject=1e-3, inject_target="law")
    rows = read_results(tmp_path / "c" / "results").to_pylist()
    assert rows[0]["injected"] and not rows[0]["verify_passed"] and rows[0]["verify_law"] > 1e-6
    assert not rows[1]["injected"] and rows[1]["verify_passed"] and rows[1]["verify_law"] < 1e-6
    assert [p.name for p in rep.failures] == ["instance-00000.json"] and not rep.passed


def test_clean_campaign_passes(tmp_path):
    rep = run_campaign(6, 1, tmp_path / "c", max_T=8, backend="all", workers=1, progress=False)
    assert rep.passed and rep.summary["failed"] == 0 and not (tmp_path / "c" / "failures").exists()
    w = rep.summary["worst"]
    assert w["verify_cost"]["value"] < 1e-8 and w["verify_law"]["value"] < 1e-6
    assert w["verify_n0"]["value"] is None or w["verify_n0"]["value"] < 1e-6


@pytest.mark.parametrize("args, match", [
    (["--instances", "0"], "--instances"), (["--max-T", "100"], "largest horizon"),
    (["--seed", "-1"], "--seed"),
])
def test_bad_arguments_exit_2(tmp_path, capsys, args, match):
    base = {"--instances": "2", "--seed": "0", "--out": str(tmp_path / "o")}
    for k, v in zip(args[::2], args[1::2]):
        base[k] = v
    argv = ["campaign"] + [x for kv in base.items() for x in kv] + ["--no-progress"]
    assert main(argv) == 2
    assert match in capsys.readouterr().err
