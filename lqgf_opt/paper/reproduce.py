"""``lqgf reproduce``: regenerate the paper's figures, check its claims, list its errata.

Writes into the output folder:

- ``fig1_scalar.{png,pdf,json}`` and ``fig2_robot*.{png,pdf,json}``;
- ``fig_constrained_*.{png,pdf,json}``: the section "Beyond the paper: constraints"
  (:mod:`.constrained_experiments`, :mod:`.constrained_claims`);
- ``claims.json``: every claim and erratum with its numbers (machine-readable);
- ``REPORT.md``: the human report.

Everything random is seeded, so two runs give the same ``claims.json`` except
for its ``run`` block (date, timings).
"""

from __future__ import annotations

import json
import platform
import sys
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

from . import constrained_claims as cclaims
from .claims import ClaimResult, _plain, run_claims
from .constrained_experiments import run_experiments
from .constrained_figures import constrained_figures
from .constrained_report import constrained_section
from .constrained_setup import ConstrainedSettings
from .context import ROBOT_WEIGHTS, Context, Settings
from .errata import collect_errata
from .figures import fig2_data, figure1, figure2

__all__ = ["Reproduction", "reproduce", "environment"]


@dataclass
class Reproduction:
    out: Path
    claims: list[ClaimResult]
    errata: list[dict[str, Any]]
    figures: list[Path]
    elapsed_s: float
    findings: list[dict[str, Any]] = field(default_factory=list)
    section: list[str] = field(default_factory=list)
    constrained_settings: ConstrainedSettings | None = None
    constrained_timing: dict[str, Any] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.claims) and not any(e["error"] for e in self.errata)


def environment() -> dict[str, str]:
    """Versions of Python, the platform and every package the results depend on."""
    env = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("lqgf-opt", "numpy", "scipy", "cvxpy", "clarabel", "casadi", "matplotlib"):
        try:
            env[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            env[pkg] = "not installed"
    return env


def _slug(text: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in text).strip("_").lower()


def reproduce(out: str | Path = "reproduction", *, quick: bool = False, workers: int = 2,
              log=None) -> Reproduction:
    """Run the whole reproduction and write its files.

    Parameters
    ----------
    out : path
        Output folder (created).
    quick : bool
        Smaller Monte Carlo runs and Fig. 2 grid, for CI; every claim is still checked.
    workers : int
        Processes for the Monte Carlo runs (the numbers do not depend on it).
    log : callable, optional
        Receives progress lines; default prints them to stderr.

    Returns
    -------
    Reproduction
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))

    def progress(msg: str) -> None:
        log(f"[{time.perf_counter() - t0:7.1f} s] {msg}")

    settings = Settings.make(quick=quick, workers=workers)
    ctx = Context(settings, progress=progress)

    progress("Fig. 1 (scalar system)")
    figures = figure1({"R=1": ctx.example("scalar_R1"), "R=100": ctx.example("scalar_R100")}, out)

    claims = run_claims(ctx)
    by_id = {c.id: c for c in claims}
    mc_points = by_id["fig2a-montecarlo"].measured.get("points", []) if "fig2a-montecarlo" in by_id else []
    for i, weights in enumerate(ROBOT_WEIGHTS):
        progress(f"Fig. 2 (robot, {weights})")
        data = fig2_data(ctx.robot(weights), settings.gammas, settings.alphas)
        stem = "fig2_robot" if i == 0 else f"fig2_robot_{_slug(weights)}"
        figures += figure2(data, out, mc_points if i == 0 else (), label=weights, stem=stem)
    errata = collect_errata(ctx)
    extra = _constraints_section(out, quick, workers, progress) if cclaims.CONSTRAINED_CLAIMS else {}
    claims += extra.get("claims", [])
    figures += extra.get("figures", [])
    elapsed = time.perf_counter() - t0
    rep = Reproduction(out, claims, errata, figures, elapsed, extra.get("findings", []),
                       extra.get("section", []), extra.get("settings"), extra.get("timing", {}))
    _write_json(rep, settings, ctx)
    _write_report(rep, settings, ctx)
    progress(f"done: {sum(c.passed for c in claims)}/{len(claims)} claims PASS; report in {out / 'REPORT.md'}")
    return rep


def _constraints_section(out: Path, quick: bool, workers: int, progress) -> dict[str, Any]:
    """Run the constraint experiments; their claims, findings, figures and report lines.

    Skipped when there are no constrained claims (tests of the paper's part
    empty :data:`.constrained_claims.CONSTRAINED_CLAIMS`).
    """
    cs = ConstrainedSettings.make(quick=quick)
    t0 = time.perf_counter()
    progress(f"Beyond the paper: constraints ({cs.describe()})")
    res = run_experiments(cs, workers=workers, progress=progress)
    claims = cclaims.run_constrained_claims(res, cs)
    findings = cclaims.findings(res, cs)
    progress("constraints: figures")
    figures, fig_errors = constrained_figures(res, cs, out)
    timing = dict(res["timing"], total_wall_s=round(time.perf_counter() - t0, 2))
    res = dict(res, timing=timing)
    section = constrained_section(claims, findings, res, cs, _fmt, fig_errors)
    return {"claims": claims, "findings": findings, "figures": figures, "section": section,
            "settings": cs, "timing": timing}


def _write_json(rep: Reproduction, settings: Settings, ctx: Context) -> None:
    payload = {
        "summary": {"claims": len(rep.claims), "passed": sum(c.passed for c in rep.claims),
                    "failed": [c.id for c in rep.claims if not c.passed],
                    "errata": len(rep.errata), "all_passed": rep.passed},
        "settings": asdict(settings) | {"workers": None} | (
            {"constrained": asdict(rep.constrained_settings)} if rep.constrained_settings else {}),
        "claims": [c.to_json() for c in rep.claims],
        "findings": _plain(rep.findings),
        "errata": rep.errata,
        "figures": sorted(p.name for p in rep.figures),
        # not part of the reproducible numbers:
        "run": {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                "elapsed_s": round(rep.elapsed_s, 2), "timings_s": ctx.timings,
                "constrained_timing_s": rep.constrained_timing, "workers": settings.workers,
                "environment": environment()},
    }
    (rep.out / "claims.json").write_text(json.dumps(payload, indent=1, sort_keys=False) + "\n")


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, dict):
        if set(v) == {"value", "bound", "tolerance", "passed"}:  # one check of `lqgf verify`
            op = "<=" if v["bound"] == "upper" else ">="
            return f"{_fmt(v['value'])} ({op} {_fmt(v['tolerance'])}{'' if v['passed'] else ', FAILED'})"
        return "; ".join(f"{k}: {_fmt(x)}" for k, x in v.items())
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v[:6]) + (", ..." if len(v) > 6 else "") + "]"
    return str(v)


def _write_report(rep: Reproduction, settings: Settings, ctx: Context) -> None:
    L: list[str] = []
    npass = sum(c.passed for c in rep.claims)
    L += ["# Reproduction of Cheng & Tang, *LQG Control with Time-Varying Disturbance Forecast*", ""]
    L += [f"**{npass} of {len(rep.claims)} claims PASS**" + ("" if rep.passed else " — see FAIL rows below") + ".",
          f"Mode: {'quick (CI)' if settings.quick else 'full'}; generated by `lqgf reproduce` "
          f"in {rep.elapsed_s:.1f} s. Conventions and derivations: `docs/theory.md`.", ""]
    L += ["## Claims", "", "| | id | source | claim | check | measured |", "|---|---|---|---|---|---|"]
    for c in rep.claims:
        if c.id.startswith("constrained-"):  # in their own section below
            continue
        measured = c.error.splitlines()[0] if c.error else _fmt(c.measured)
        cell = lambda s: s.replace("|", "\\|").replace("\n", " ")
        L.append(f"| {'PASS' if c.passed else '**FAIL**'} | `{c.id}` | {cell(c.source)} | {cell(c.statement)} | "
                 f"{cell(c.method)} | {cell(measured)} |")
    L += ["", "## Figures", ""]
    L += ["Fig. 1: scalar system (T = 20, A = B = C = Q = X = 1, W = V = 1). (a), (c): N_0(hat-w_t^(tau)) "
          "for R = 1 and R = 100; (b), (d): P_t.", "", "![Fig. 1](fig1_scalar.png)", ""]
    L += ["Fig. 2: robot system (Eqs. 26, 28; T = 50, H = 5, C = X = V = I), window forecast family. "
          "Eq. 27 is missing from the source; the main figure uses Q = I, R = I. Monte Carlo "
          "estimates of the optimal law are marked in (a); panel (c), not in the paper, shows "
          "them minus J* with 95% intervals, which are too narrow to see in (a). The other "
          "choices of Eq. 27 follow.", "",
          "![Fig. 2](fig2_robot.png)", ""]
    for w in list(ROBOT_WEIGHTS)[1:]:
        L += [f"Fig. 2 with Eq. 27 taken as {w}:", "", f"![Fig. 2, {w}](fig2_robot_{_slug(w)}.png)", ""]
    L += ["Each figure has a `.pdf` and a `.json` of its plotted numbers beside it.", ""]
    L += rep.section
    L += ["## Errata and ambiguities", "",
          "Found by deriving every recursion from the dynamic program and comparing with the printed "
          "equations; the evidence is computed on the paper's own examples.", ""]
    for e in rep.errata:
        L += [f"### {e['location']} ({e['kind']})", "", f"- printed: `{e['printed']}`",
              f"- corrected: {e['corrected']}"]
        if e["error"]:
            L.append(f"- **evidence failed**: {e['error'].splitlines()[0]}")
        for k, v in e["evidence"].items():
            L.append(f"- {k}: {_fmt(v)}")
        L.append("")
    env = environment()
    L += ["## Environment", "", "| item | value |", "|---|---|"]
    L += [f"| {k} | {v} |" for k, v in env.items()]
    L += [f"| seed (Monte Carlo base) | {settings.seed} |",
          f"| Monte Carlo samples | {settings.mc_samples} per example, {settings.fig2_mc_samples} per Fig. 2 point |",
          f"| date (UTC) | {datetime.now(timezone.utc).isoformat(timespec='seconds')} |",
          f"| run time | {rep.elapsed_s:.1f} s |", ""]
    if ctx.timings:
        L += ["Timings of the long steps (s): " + ", ".join(f"{k}: {v}" for k, v in ctx.timings.items()), ""]
    (rep.out / "REPORT.md").write_text("\n".join(L))
