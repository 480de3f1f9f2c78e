"""Verification campaign: the closed form against the stacked program on many random instances.

``run_campaign(N, S, out)`` draws instances ``0..N-1`` of seed ``S``
(:mod:`lqgf_opt.sweep.instances`), solves each in closed form and by the
stacked program (:func:`lqgf_opt.verify.verify`), and stores one row per
instance in the same resumable Parquet store as a sweep, under
``out/results``.  Then it writes:

- ``out/summary.json``: the worst cost, law and N0 agreement over all
  instances (with the instance that attains it), pass/fail counts, coverage
  counts of every feature, histograms (counts per decade);
- ``out/REPORT.md``: the same, readable;
- ``out/agreement.png``: the histograms (needs matplotlib, extra ``plot``);
- ``out/failures/instance-NNNNN.json``: every failing instance (a check
  failed or a solve raised) as a problem file that reproduces it
  (``lqgf verify out/failures/instance-NNNNN.json``).

``inject`` perturbs the closed-form answer on every other instance before
the comparison (J* by a relative ``inject``, or the first feedback gain), so
the failure path can be exercised: the checks must catch it and the
instances must be saved.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import ValidationError
from .instances import GENERATOR_VERSION, features, make_instance
from .runner import FLUSH_S, RunSummary, run
from .spec import problem_hash
from .store import ResultStore, read_results
from .tasks import VERIFY_COLUMNS, verify_summary

__all__ = ["MAX_T", "MAX_INSTANCES", "CampaignTask", "CampaignReport", "run_campaign", "campaign_columns"]

#: Largest horizon a campaign draws (the stacked program grows as T^2).
MAX_T = 40
#: Largest number of instances of one campaign.
MAX_INSTANCES = 1_000_000

FEATURE_COLUMNS = (("model", "str"), ("time_varying", "bool"), ("n", "int"), ("m", "int"), ("k", "int"),
                   ("T", "int"), ("V", "str"), ("Q_singular", "bool"), ("X_singular", "bool"),
                   ("tW_zero", "bool"), ("rank_deficient", "bool"))

#: Agreement measures of the report: column, label, tolerance key of lqgf_opt.verify.TOLERANCES.
METRICS = (("verify_cost", "cost |J - J*| / J*", "cost"),
           ("verify_law", "law (u-responses, relative)", "law"),
           ("verify_n0", "N0 (worst portion, relative)", "N0"))


def campaign_columns() -> tuple:
    return ((("point", "int"), ("seed", "int")) + FEATURE_COLUMNS
            + (("injected", "bool"), ("problem_hash", "str"), ("status", "str"), ("error", "str"),
               ("seconds", "float"), ("cost_total", "float")) + VERIFY_COLUMNS)


def _perturb(sol: Any, target: str, eps: float) -> Any:
    if target == "cost":
        return dataclasses.replace(sol, cost=dataclasses.replace(sol.cost, total=sol.cost.total * (1.0 + eps)))
    K = np.array(sol.K, copy=True)
    K[0] *= 1.0 + eps
    K.setflags(write=False)
    return dataclasses.replace(sol, K=K)


@dataclass(frozen=True)
class CampaignTask:
    """What a worker needs to check instances of one campaign (picklable)."""

    seed: int
    max_T: int
    backend: str
    qp_solver: str
    inject: float = 0.0
    inject_target: str = "cost"

    def injected(self, index: int) -> bool:
        return self.inject != 0.0 and index % 2 == 0

    def run(self, index: int, descriptor: Any = None) -> dict[str, Any]:
        import lqgf_opt
        from ..verify import verify

        row: dict[str, Any] = {"point": int(index), "seed": self.seed, "injected": self.injected(index)}
        t0 = time.perf_counter()
        stage = "instance"
        try:
            data = make_instance(self.seed, index, self.max_T)
            row["problem_hash"] = problem_hash(data)
            problem = lqgf_opt.parse_problem(data)
            row.update(features(problem, data))
            stage = "solve"
            sol = lqgf_opt.solve(problem)
            row["cost_total"] = float(sol.cost.total)
            if row["injected"]:
                sol = _perturb(sol, self.inject_target, self.inject)
            stage = "verify"
            report = verify(problem, self.backend, qp_solver=self.qp_solver, solution=sol)
            row.update(verify_summary(report, problem.forecast.K))
            row["status"], row["error"] = "ok", None
        except Exception as exc:  # noqa: BLE001 - a failing instance is a finding, not a crash
            row["status"] = "error"
            row["error"] = f"{stage}: {type(exc).__name__}: {str(exc).strip() or type(exc).__name__}"
        row["seconds"] = time.perf_counter() - t0
        return row

    def failure_row(self, index: int, descriptor: Any, message: str) -> dict[str, Any]:
        return {"point": int(index), "seed": self.seed, "injected": self.injected(index),
                "problem_hash": problem_hash(make_instance(self.seed, index, self.max_T)),
                "status": "error", "error": message, "seconds": None}


@dataclass
class CampaignReport:
    """Outcome of :func:`run_campaign`.

    Attributes
    ----------
    summary : dict
        The contents of ``summary.json``.
    run : RunSummary
    out : Path
    failures : list of Path
        Saved problem files of the failing instances.
    plot : Path or None
        ``agreement.png``, when matplotlib is installed.
    """

    summary: dict
    run: RunSummary
    out: Path
    failures: list
    plot: Path | None

    @property
    def passed(self) -> bool:
        return self.summary["failed"] == 0 and self.summary["instances"] > 0

    def text(self) -> str:
        return _text(self.summary)


def _check_args(instances: int, seed: int, max_T: int, inject: float, inject_target: str) -> None:
    for name, v, lo, hi in (("--instances", instances, 1, MAX_INSTANCES), ("--seed", seed, 0, None),
                            ("--max-T", max_T, 2, MAX_T)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo or (hi is not None and v > hi):
            bound = f"between {lo} and {hi}" if hi is not None else f">= {lo}"
            raise ValidationError(f"{name}: expected an integer {bound}, found {v!r}"
                                  + (" (the stacked program grows as T^2; "
                                     f"{MAX_T} is the largest horizon a campaign draws)"
                                     if name == "--max-T" and isinstance(v, int) and v > MAX_T else ""))
    if not (isinstance(inject, (int, float)) and math.isfinite(inject)):
        raise ValidationError(f"--inject-error: expected a finite number, found {inject!r}")
    if inject_target not in ("cost", "law"):
        raise ValidationError(f"--inject-target: must be cost or law, found {inject_target!r}")


def run_campaign(instances: int, seed: int, out: str | Path, *, max_T: int = 12, backend: str = "all",
                 qp_solver: str = "piqp", workers: int | None = None, scheduler: str | None = None,
                 restart: bool = False, progress: bool | None = None, inject: float = 0.0,
                 inject_target: str = "cost", flush_seconds: float = FLUSH_S) -> CampaignReport:
    """Cross-validate the closed form against the stacked program on random instances.

    Parameters
    ----------
    instances : int
        N, the number of instances (0..N-1).
    seed : int
        Campaign seed S; instance i depends on (S, i) only.
    out : path
        Output folder (results in ``out/results``, resumable).
    max_T : int
        Largest horizon drawn (2..:data:`MAX_T`).
    backend, qp_solver : str
        As for :func:`lqgf_opt.verify.verify`.
    workers, scheduler, restart, progress, flush_seconds
        As for :func:`lqgf_opt.sweep.run_sweep`.
    inject : float
        Perturb the closed-form answer of every even instance by this relative
        amount before comparing (0: none).  A self-test of the campaign.
    inject_target : {"cost", "law"}
        What to perturb: J*, or the feedback gain K_0.

    Returns
    -------
    CampaignReport

    Raises
    ------
    ValidationError
        Bad arguments, or ``out`` holds another campaign (unless ``restart``).
    MissingDependencyError
        pyarrow (``sweep``), dask (``dask``), cvxpy/casadi for the backends.

    Examples
    --------
    >>> rep = run_campaign(20, 0, "campaign-out", backend="cvxpy")  # doctest: +SKIP
    >>> rep.summary["worst"]["verify_cost"]["value"] < 1e-8          # doctest: +SKIP
    True
    """
    _check_args(instances, seed, max_T, inject, inject_target)
    if backend not in ("cvxpy", "casadi", "all"):
        raise ValidationError(f"--backend: must be one of cvxpy, casadi, all; found {backend!r}")
    from ..exceptions import missing_dependency

    for name in ("cvxpy", "casadi"):
        if backend in (name, "all"):
            try:
                __import__(name)
            except ImportError:
                raise missing_dependency(name, name) from None
    out = Path(out)
    task = CampaignTask(seed=seed, max_T=max_T, backend=backend, qp_solver=qp_solver, inject=float(inject),
                        inject_target=inject_target)
    identity = {"instances": instances, "seed": seed, "max_T": max_T, "backend": backend,
                "qp_solver": qp_solver, "inject": float(inject), "inject_target": inject_target,
                "generator": GENERATOR_VERSION}
    out.mkdir(parents=True, exist_ok=True)
    with ResultStore(out / "results", kind="campaign", identity=identity, columns=campaign_columns(),
                     n_points=instances, restart=restart) as store:
        summary_run = run(task, store, lambda i: None, workers=workers, scheduler=scheduler,
                          progress=progress, desc="campaign", flush_seconds=flush_seconds)
        rows = read_results(out / "results").to_pylist()
    failing = [r for r in rows if r["status"] != "ok" or not r["verify_passed"]]
    fdir = out / "failures"
    saved = []
    if restart and fdir.exists():
        for p in fdir.glob("instance-*.json"):
            p.unlink()
    if failing:
        fdir.mkdir(exist_ok=True)
        for r in failing:
            path = fdir / f"instance-{r['point']:05d}.json"
            data = make_instance(seed, r["point"], max_T)
            path.write_text(json.dumps(data, indent=1) + "\n")
            saved.append(path)
    summary = _summarise(rows, failing, identity, summary_run, saved, out)
    plot = _plot(rows, out / "agreement.png")
    summary["plot"] = plot.name if plot is not None else None
    (out / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False, default=str) + "\n")
    (out / "REPORT.md").write_text(_markdown(summary))
    return CampaignReport(summary=summary, run=summary_run, out=out, failures=saved, plot=plot)


# ---------------------------------------------------------------------- the report
_BINS = np.arange(-17, 3)  # decades 1e-17 .. 1e2; values outside go to the end bins


def _decades(values: list[float]) -> dict[str, int]:
    """Counts per decade: key ``"1e-12"`` counts values in [1e-12, 1e-11).

    The first bin also counts smaller values and zeros, the last larger ones and inf.
    """
    out = {f"1e{int(b)}": 0 for b in _BINS}
    for v in values:
        if not math.isfinite(v):
            key = f"1e{int(_BINS[-1])}"
        elif v <= 0:
            key = f"1e{int(_BINS[0])}"
        else:
            key = f"1e{int(np.clip(math.floor(math.log10(v)), _BINS[0], _BINS[-1]))}"
        out[key] += 1
    return out


def _finite(v: float) -> float | None:
    return v if v is not None and math.isfinite(v) else None


def _summarise(rows, failing, identity, rs: RunSummary, saved, out: Path) -> dict:
    from ..verify import TOLERANCES

    ok = [r for r in rows if r["status"] == "ok"]
    injected = {r["point"] for r in rows if r["injected"]}
    worst = {}
    hist = {}
    for col, label, tol in METRICS:
        vals = [(r[col], r["point"]) for r in ok if r[col] is not None]
        clean = [(v, p) for v, p in vals if p not in injected]
        hist[col] = _decades([v for v, _ in vals])
        entry = {"label": label, "tolerance": TOLERANCES[tol]}
        for name, pool in (("value", vals), ("uninjected", clean)):
            if pool:
                v, p = max(pool, key=lambda vp: (math.isinf(vp[0]), vp[0]))
                entry[name] = _finite(v) if math.isfinite(v) else "inf"
                entry[f"{name}_instance"] = p
            else:
                entry[name] = None
        worst[col] = entry
    coverage: dict[str, Any] = {}
    for name, kind in FEATURE_COLUMNS:
        if kind == "bool":
            coverage[name] = sum(bool(r[name]) for r in rows)
        elif kind == "str":
            c: dict[str, int] = {}
            for r in rows:
                if r[name] is not None:
                    c[r[name]] = c.get(r[name], 0) + 1
            coverage[name] = dict(sorted(c.items()))
        else:
            vals = [r[name] for r in rows if r[name] is not None]
            coverage[name] = [min(vals), max(vals)] if vals else None
    secs = [r["seconds"] for r in rows if r["seconds"] is not None]
    return {
        "campaign": identity,
        "instances": len(rows),
        "passed": len(rows) - len(failing),
        "failed": len(failing),
        "errors": sum(r["status"] != "ok" for r in rows),
        "injected": sum(bool(r["injected"]) for r in rows),
        "worst": worst,
        "histograms": hist,
        "coverage": coverage,
        "failures": [{"instance": r["point"], "file": str(Path("failures") / f"instance-{r['point']:05d}.json"),
                      "injected": bool(r["injected"]),
                      "why": r["error"] if r["status"] != "ok" else r["verify_worst_check"],
                      "problem_hash": r["problem_hash"]} for r in failing],
        "run": {"seconds": rs.seconds, "computed": rs.computed, "already_stored": rs.already,
                "executor": rs.executor, "workers": rs.workers,
                "seconds_per_instance_median": float(np.median(secs)) if secs else None},
    }


def _fmt(v) -> str:
    if v is None:
        return "n/a"
    if v == "inf":
        return "inf"
    return f"{v:.3e}"


def _text(summary: dict) -> str:
    c = summary["campaign"]
    lines = [f"lqgf campaign: {summary['instances']} instances, seed {c['seed']}, T <= {c['max_T']}, "
             f"backend {c['backend']}: {summary['passed']} passed, {summary['failed']} failed"
             + (f" ({summary['errors']} raised)" if summary["errors"] else "")
             + (f"; error injected into {summary['injected']}" if summary["injected"] else "")]
    lines.append("")
    lines.append(f"  {'agreement':<32s}{'worst':>12s}{'instance':>10s}{'tolerance':>12s}")
    for col, entry in summary["worst"].items():
        inst = entry.get("value_instance", "")
        lines.append(f"  {entry['label']:<32s}{_fmt(entry['value']):>12s}{str(inst):>10s}"
                     f"{entry['tolerance']:>12.1e}")
        if summary["injected"] and entry.get("uninjected") is not None:
            lines.append(f"  {'  without injected instances':<32s}{_fmt(entry['uninjected']):>12s}"
                         f"{str(entry.get('uninjected_instance', '')):>10s}")
    lines.append("")
    lines.append("  histogram (instances per decade of the relative error)")
    cols = list(summary["histograms"])
    lines.append(f"  {'decade':<10s}" + "".join(f"{col[7:]:>8s}" for col in cols))
    keys = list(summary["histograms"][cols[0]])
    used = [i for i, k in enumerate(keys) if any(summary["histograms"][col][k] for col in cols)]
    for k in keys[min(used):max(used) + 1] if used else []:
        lines.append(f"  {'[' + k + ')':<10s}" + "".join(f"{summary['histograms'][col][k]:>8d}" for col in cols))
    cov = summary["coverage"]
    lines.append("")
    lines.append("  coverage: " + ", ".join(f"{name} {val}" for name, val in cov.items()))
    if summary["failures"]:
        lines.append("")
        lines.append(f"  {len(summary['failures'])} failing instance(s) saved (rerun: lqgf verify FILE):")
        for f in summary["failures"][:10]:
            lines.append(f"    {f['file']}{'  (injected)' if f['injected'] else ''}: {f['why']}")
        if len(summary["failures"]) > 10:
            lines.append(f"    ... {len(summary['failures']) - 10} more in summary.json")
    return "\n".join(lines)


def _markdown(summary: dict) -> str:
    head = ["# Verification campaign", "",
            "The closed form (Theorem 3.1) against the stacked causal-feedback program on random "
            "instances; every number is the worst relative error over the instances.", ""]
    body = "```\n" + _text(summary) + "\n```\n"
    plot = f"\n![agreement histograms]({summary['plot']})\n" if summary.get("plot") else ""
    return "\n".join(head) + body + plot


def _plot(rows, path: Path) -> Path | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    from ..verify import TOLERANCES

    fig, axes = plt.subplots(1, len(METRICS), figsize=(4 * len(METRICS), 3.2), constrained_layout=True)
    for ax, (col, label, tol) in zip(axes, METRICS):
        vals = np.array([r[col] for r in rows if r["status"] == "ok" and r[col] is not None], dtype=float)
        finite = vals[np.isfinite(vals)]
        logs = np.log10(np.maximum(finite, 1e-17))
        ax.hist(logs, bins=np.arange(-17.5, 3.0, 0.5), color="tab:blue")
        ax.axvline(np.log10(TOLERANCES[tol]), color="tab:red", ls="--", label=f"tolerance {TOLERANCES[tol]:.0e}")
        ax.set_xlabel(f"log10 {label}")
        ax.set_ylabel("instances")
        ax.legend(fontsize=8)
    fig.suptitle(f"closed form vs stacked program, {len(rows)} instances")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

