"""`lqgf reproduce`: figures, claims, errata, determinism, and FAIL reporting."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import lqgf_opt.paper.claims as claims_mod
import lqgf_opt.paper.constrained_claims as cclaims_mod
import lqgf_opt.paper.errata as errata_mod
import lqgf_opt.paper.reproduce as repro_mod
from lqgf_opt.paper.claims import CLAIMS, Claim, run_claims
from lqgf_opt.paper.context import Context, Settings

CHEAP = [c for c in CLAIMS if c.id.startswith(("fig1-", "fig2b-", "remark1", "eq25-montecarlo-scalar"))]


def test_claim_ids_cover_the_paper():
    ids = {c.id for c in CLAIMS}
    for ex in ("scalar_R1", "scalar_R100", "robot"):
        for kind in ("eq25-program", "eq25-montecarlo", "eq21-law", "remarks23-ordering"):
            assert f"{kind}-{ex}" in ids
    assert {"remark1-jest", "fig1-bounds", "fig1-flat-R1", "fig1-distinct-R100", "fig2a-montecarlo"} <= ids
    for w in ("Q=I, R=I", "Q=diag(1,1,0,0), R=I", "Q=diag(1,1,0,0), R=0.01 I"):
        assert f"fig2a-monotone-{w}" in ids and f"fig2b-jest-{w}" in ids
    errata = {e.id for e in errata_mod.ERRATA}
    assert {"window-convention", "eq27-missing", "eq20-first-case"} <= errata


def test_cheap_claims_pass_and_are_deterministic():
    a = run_claims(Context(Settings.make(quick=True, workers=1)), CHEAP)
    b = run_claims(Context(Settings.make(quick=True, workers=2)), CHEAP)
    assert all(r.passed for r in a), [(r.id, r.error or r.measured) for r in a if not r.passed]
    # same seed, different worker count: identical numbers
    assert [r.to_json() for r in a] == [r.to_json() for r in b]


def _wrong_solve(real):
    """A closed form with a deliberately wrong N_0 (10% too large)."""
    def solve(problem, forecast=None):
        sol = real(problem, forecast)
        object.__setattr__(sol, "N0", sol.N0 * 1.1)
        return sol
    return solve


def test_a_wrong_closed_form_makes_claims_fail(monkeypatch):
    import lqgf_opt.paper.context as ctx_mod
    monkeypatch.setattr(ctx_mod, "solve", _wrong_solve(ctx_mod.solve))
    res = {r.id: r for r in run_claims(Context(Settings.make(quick=True, workers=1)),
                                       [c for c in CLAIMS if c.id in ("fig1-bounds",)])}
    assert not res["fig1-bounds"].passed  # N_0 <= 0.62 no longer holds


def test_a_raising_check_is_a_fail():
    def broken(ctx):
        raise RuntimeError("deliberately broken")
    res = run_claims(Context(Settings.make(quick=True)), [Claim("x", "nowhere", "s", "m", broken)])
    assert not res[0].passed and "deliberately broken" in res[0].error


def test_reproduce_reports_fail_and_exits_nonzero(tmp_path, monkeypatch):
    def wrong(ctx):
        return False, {"value": 1.0}
    monkeypatch.setattr(claims_mod, "CLAIMS", CHEAP[:1] + [Claim("always-false", "test", "s", "m", wrong)])
    monkeypatch.setattr(errata_mod, "ERRATA", [])
    monkeypatch.setattr(repro_mod, "ROBOT_WEIGHTS", {"Q=I, R=I": None})
    monkeypatch.setattr(cclaims_mod, "CONSTRAINED_CLAIMS", [])  # no constraint section: keeps this fast
    rep = repro_mod.reproduce(tmp_path, quick=True, workers=1, log=lambda m: None)
    assert not rep.passed
    text = (tmp_path / "REPORT.md").read_text()
    assert "**FAIL** | `always-false`" in text
    data = json.loads((tmp_path / "claims.json").read_text())
    assert data["summary"]["failed"] == ["always-false"] and not data["summary"]["all_passed"]


def test_cli_reproduce_exit_status(tmp_path):
    out = subprocess.run([sys.executable, "-m", "lqgf_opt.cli", "reproduce", "--workers", "0"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "--workers" in out.stderr and "Traceback" not in out.stderr


def test_quick_reproduction_end_to_end(tmp_path):
    out = subprocess.run([sys.executable, "-m", "lqgf_opt.cli", "reproduce", "--quick", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr[-3000:]
    for stem in ("fig1_scalar", "fig2_robot", "fig2_robot_q_diag_1_1_0_0___r_i", "fig2_robot_q_diag_1_1_0_0___r_0_01_i"):
        for ext in ("png", "pdf", "json"):
            assert (tmp_path / f"{stem}.{ext}").stat().st_size > 0, f"{stem}.{ext}"
    for stem in ("calibration", "price", "lead", "energy", "baselines"):
        for ext in ("png", "pdf", "json"):
            assert (tmp_path / f"fig_constrained_{stem}.{ext}").stat().st_size > 0, f"{stem}.{ext}"
    data = json.loads((tmp_path / "claims.json").read_text())
    constrained = {c.id for c in cclaims_mod.CONSTRAINED_CLAIMS}
    assert len(constrained) == 10 and all(i.startswith("constrained-") for i in constrained)
    assert {c["id"] for c in data["claims"]} == {c.id for c in CLAIMS} | constrained
    assert all(c["passed"] for c in data["claims"]), [c["id"] for c in data["claims"] if not c["passed"]]
    assert len(data["errata"]) == len(errata_mod.ERRATA) and not any(e["error"] for e in data["errata"])
    fig1 = json.loads((tmp_path / "fig1_scalar.json").read_text())
    assert len(fig1["rows"]["R=1"]["N0"]) == 210 and np.isclose(fig1["rows"]["R=1"]["P"][0], (1 + 5 ** 0.5) / 2)
    assert [f["id"] for f in data["findings"]] == ["constrained-finding-forecast-value", "constrained-finding-saturated"]
    assert not any(f["error"] for f in data["findings"])
    assert data["settings"]["constrained"]["quick"] and data["run"]["constrained_timing_s"]["points"] > 0
    report = (tmp_path / "REPORT.md").read_text()
    assert "## Errata and ambiguities" in report and "## Environment" in report and "FAIL" not in report
    section = report[report.index("## Beyond the paper: constraints"):report.index("## Errata and ambiguities")]
    assert "**10 of 10 constrained claims PASS.**" in section
    for head in ("### 1. Calibration", "### 2. Price", "### 3. Lead time", "### 4. Energy frontier",
                 "### 5. Baselines", "### Findings", "![fig_constrained_energy](fig_constrained_energy.png)"):
        assert head in section, head
    assert "Table not available" not in section and "figure not drawn" not in section


@pytest.mark.slow
def test_two_quick_runs_give_identical_claims(tmp_path):
    """Determinism of the whole report: same numbers, whatever the worker count."""
    outs = []
    for i, workers in enumerate(("2", "1")):
        out = tmp_path / f"run{i}"
        res = subprocess.run([sys.executable, "-m", "lqgf_opt.cli", "reproduce", "--quick", "--out", str(out),
                              "--workers", workers], capture_output=True, text=True, timeout=900)
        assert res.returncode == 0, res.stderr[-2000:]
        data = json.loads((out / "claims.json").read_text())
        data.pop("run")  # date and timings only
        outs.append(data)
    # the constraint section too (its grid points run in 2 processes, then in 1)
    assert sum(c["id"].startswith("constrained-") for c in outs[0]["claims"]) == 10 and outs[0]["findings"]
    assert outs[0] == outs[1]
