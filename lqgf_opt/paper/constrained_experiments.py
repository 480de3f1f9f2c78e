"""The five constraint experiments: every solve and simulation, as plain numbers.

Each grid point is one job (a constrained solve, its exact violation
probabilities from the policy's closed loop, and where asked a seeded Monte
Carlo run); the jobs are independent, so they run in a process pool of
``workers`` processes.  The numbers do not depend on the pool: every Monte
Carlo seed is fixed per point and Clarabel is deterministic.

A job that fails (infeasible, solver trouble) returns its error, which the
claims report as FAIL; nothing is skipped.
"""

from __future__ import annotations

import os
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Callable

import numpy as np

from .constrained_setup import ConstrainedSettings, box_spec, energy_spec, robot_problem

__all__ = ["run_experiments", "point_job"]


def _chance_summary(values) -> list[dict]:
    """Per expanded chance constraint (side): name and per-step exact probabilities."""
    out = []
    for v in values:
        c = v.constraint
        o = c.origin or {}
        out.append({"side": f"{o.get('side', 'upper')} u[{o.get('component', 0)}]", "risk": float(c.risk),
                    "probability": [float(p) for p in v.probability], "mean": [float(x) for x in v.mean],
                    "std": [float(x) for x in v.std]})
    return out


def _energy_of(policy, problem) -> float:
    from lqgf_opt.simulation.violations import exact_constraint_values

    probe = problem.with_constraints(energy_spec(1.0))  # the budget value is irrelevant here
    return float(exact_constraint_values(policy, probe, name="energy").values[0].value)


def point_job(kind: str, cs: ConstrainedSettings, params: dict) -> dict:
    """One grid point (run in a worker process); returns plain numbers or ``{"error": ...}``.

    Parameters
    ----------
    kind : {"chance", "energy", "unconstrained", "saturated"}
    cs : ConstrainedSettings
    params : dict
        ``gamma``, ``eps``, ``H``, ``truncate``, ``mc`` (samples), ``seed``, ``budget``.
    """
    from lqgf_opt.closed_form.solver import solve
    from lqgf_opt.simulation.constraint_mc import simulate_constraints
    from lqgf_opt.simulation.violations import exact_constraint_values

    t0, c0 = time.perf_counter(), time.process_time()
    out: dict[str, Any] = {"kind": kind, **params}
    try:
        gamma = params.get("gamma", cs.gamma)
        common = dict(gamma=gamma, H=params.get("H"), truncate=params.get("truncate"))
        free = robot_problem(cs, **common)
        free_sol = solve(free)
        J_star = float(free_sol.cost.total)
        out["J_star"] = J_star
        if kind in ("chance", "energy"):
            from lqgf_opt.constrained.solve import solve_constrained

            spec = box_spec(cs, params["eps"]) if kind == "chance" else energy_spec(params["budget"])
            prob = robot_problem(cs, constraints=spec, **common)
            sol = solve_constrained(prob)
            out.update(J_c=float(sol.cost.total), price=float(sol.cost.total - J_star),
                       program_cost=float(sol.program_cost),
                       solver={k: sol.solver[k] for k in ("solver_status", "iterations", "build_s", "solve_s")})
            if kind == "chance":
                out["sides"] = _chance_summary(sol.exact.values)
                policy = sol.policy()
            else:
                v = sol.exact.values[0]
                duals = [s["dual"] for s in sol.steps[0]]
                out.update(energy=float(v.value), dual=None if duals[0] is None else float(duals[0]),
                           active=bool(sol.steps[0][0]["active"]))
            if params.get("mc"):
                res = simulate_constraints(policy, prob, int(params["mc"]), seed=int(params["seed"]),
                                           name="constrained")
                out["mc"] = {"samples": res.samples, "seed": res.seed,
                             "counts": [c.tolist() for c in res.counts],
                             "cost_mean": res.cost_mean, "cost_halfwidth": res.cost_halfwidth}
        elif kind == "unconstrained":
            prob = robot_problem(cs, constraints=box_spec(cs, params["eps"]), **common)
            rep = exact_constraint_values(free_sol.controller(), prob, name="optimal")
            out.update(cost=float(rep.cost), sides=_chance_summary(rep.values),
                       energy=_energy_of(free_sol.controller(), free))
        elif kind == "saturated":
            from lqgf_opt.simulation.policies.saturated import SaturatedController

            prob = robot_problem(cs, constraints=box_spec(cs, params["eps"]), **common)
            pol = SaturatedController(free_sol, -cs.bound, cs.bound)
            res = simulate_constraints(pol, prob, int(params["mc"]), seed=int(params["seed"]),
                                       name="saturated")
            out["mc"] = {"samples": res.samples, "seed": res.seed,
                         "counts": [c.tolist() for c in res.counts],
                         "cost_mean": res.cost_mean, "cost_halfwidth": res.cost_halfwidth}
        else:
            raise ValueError(f"unknown experiment point kind {kind!r}")
    except Exception as exc:  # reported as FAIL by the claims that need this point
        out["error"] = f"{type(exc).__name__}: {exc}"
        out["traceback"] = traceback.format_exc(limit=4)
    out["wall_s"] = time.perf_counter() - t0
    out["cpu_s"] = time.process_time() - c0
    return out


def _jobs(cs: ConstrainedSettings) -> list[tuple[str, str, dict]]:
    """(key, kind, params) of every point, the slow ones first so the pool stays busy."""
    jobs: list[tuple[str, str, dict]] = []
    for i, eps in enumerate(cs.eps_grid):
        for g in cs.gammas:
            mc = cs.mc_samples if g == cs.gamma else 0
            jobs.append((f"chance g={g:g} eps={eps:g}", "chance",
                         {"gamma": g, "eps": eps, "mc": mc, "seed": cs.seed + 1000 + i}))
    for h in range(1, cs.lead_H + 1):
        jobs.append((f"lead h={h}", "chance", {"eps": cs.eps_focus, "H": cs.lead_H, "truncate": h}))
    jobs.append(("saturated", "saturated", {"eps": cs.eps_focus, "mc": cs.baseline_samples, "seed": cs.seed + 7}))
    jobs.append(("unconstrained", "unconstrained", {"eps": cs.eps_focus}))
    return jobs


def _run(jobs, cs: ConstrainedSettings, workers: int, progress: Callable[[str], None], stage: str) -> dict:
    results: dict[str, dict] = {}
    n = len(jobs)
    if workers <= 1 or n == 1:
        for i, (key, kind, params) in enumerate(jobs):
            results[key] = point_job(kind, cs, params)
            progress(f"constraints, {stage}: {i + 1}/{n} points ({key})")
        return results
    # the platform's default start method, as the Monte Carlo engine uses (fork on Linux)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futs = {pool.submit(point_job, kind, cs, params): key for key, kind, params in jobs}
        for i, fut in enumerate(as_completed(futs)):
            results[futs[fut]] = fut.result()
            progress(f"constraints, {stage}: {i + 1}/{n} points ({futs[fut]})")
    return {key: results[key] for key, _, _ in jobs}


def run_experiments(cs: ConstrainedSettings, *, workers: int = 2,
                    progress: Callable[[str], None] = lambda msg: None) -> dict:
    """Run every point of the five experiments.

    Parameters
    ----------
    cs : ConstrainedSettings
    workers : int
        Processes (1: in this process).  The numbers do not depend on it.
    progress : callable
        Receives one line per finished point.

    Returns
    -------
    dict
        ``points`` (key -> point result), ``energy_E0`` (the unconstrained
        law's expected input energy), ``timing`` (wall and CPU seconds per
        stage, summed CPU seconds of the points).
    """
    workers = max(1, min(int(workers), os.cpu_count() or 1))
    t0 = time.perf_counter()
    points = _run(_jobs(cs), cs, workers, progress, "chance, lead and baselines")
    t1 = time.perf_counter()
    unc = points["unconstrained"]
    if "error" in unc:
        E0 = float("nan")
        energy_jobs = []
    else:
        E0 = unc["energy"]
        energy_jobs = [(f"energy c={f:g} E0", "energy", {"budget": f * E0, "fraction": f})
                       for f in cs.energy_fractions]
    points.update(_run(energy_jobs, cs, workers, progress, "energy frontier") if energy_jobs else {})
    t2 = time.perf_counter()
    cpu = sum(p["cpu_s"] for p in points.values())
    solve_s = [p["solver"]["solve_s"] for p in points.values() if "solver" in p]
    build_s = [p["solver"]["build_s"] for p in points.values() if "solver" in p]
    return {"points": points, "energy_E0": E0,
            "timing": {"points": len(points), "workers": workers,
                       "wall_s_chance_lead_baselines": round(t1 - t0, 2),
                       "wall_s_energy": round(t2 - t1, 2),
                       "cpu_s_points_total": round(cpu, 2),
                       "solves": len(solve_s),
                       "clarabel_solve_s_total": round(float(np.sum(solve_s)), 2),
                       "cvxpy_build_and_compile_s_total": round(float(np.sum(build_s)), 2)}}
