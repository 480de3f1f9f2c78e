"""What speeds up the grids of the constraint section of ``lqgf reproduce`` (issue 10).

Target: the whole ``lqgf reproduce`` in 10 minutes and ``--quick`` in 2 minutes on a 2-core
machine.  The constraint section's time is almost all constrained solves (one CVXPY build and
compile plus one Clarabel interior-point solve per grid point).  Three ways to cut it are
measured on the risk grid of one forecastable share (the risks change only kappa = Phi^-1(1 - eps)):

- ``each``: ``solve_constrained`` per point, as the section runs it (build, compile, solve,
  exact evaluation of the policy);
- ``param``: one CVXPY program with kappa a ``cp.Parameter``, compiled once and re-solved
  per risk (Clarabel has no warm start; an interior-point method restarts anyway);
- ``pool``: the section's own runner (``run_experiments``) with 1 and with 2 worker processes.

CPU seconds (``time.process_time``, this process; the pool is timed in wall seconds) are
reported beside wall seconds, because the machine may be shared and wall time then
says more about the other users than about the code.

Run:  python benchmarks/bench_reproduce_constraints.py [--T 20] [--eps 1e-3 1e-2 0.05 0.3]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # this checkout's lqgf_opt, not an installed one

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402

from lqgf_opt.constrained.solve import solve_constrained  # noqa: E402
from lqgf_opt.paper.constrained_experiments import run_experiments  # noqa: E402
from lqgf_opt.paper.constrained_setup import ConstrainedSettings, box_spec, robot_problem  # noqa: E402


def _timed(fn):
    c0, w0 = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - c0, time.perf_counter() - w0


def each(cs, eps_list):
    return [solve_constrained(robot_problem(cs, constraints=box_spec(cs, e))).program_cost for e in eps_list]


def param(cs, eps_list):
    """One compiled CVXPY program; kappa enters only the linear rows' sigma coefficients."""
    import cvxpy as cp

    from lqgf_opt.stacked import build_structure
    from lqgf_opt.stacked.constrained_program import CONSTRAINED_TOLERANCES, build_conic
    from lqgf_opt.stacked.constraints import chance_kappa, mean_layout

    prob0 = robot_problem(cs, constraints=box_spec(cs, eps_list[0]))
    st = build_structure(prob0.system, prob0.forecast)
    prog = build_conic(st, prob0.constraints)
    k0 = chance_kappa(eps_list[0])
    A, b, neq = prog.A.tocsr(), prog.b, prog.neq
    lin = [neq + blk.row0 for blk in prog.rows.blocks if blk.kind == "nonneg"]
    Al = A[lin].tocsc()
    aux = np.zeros(Al.shape[1])
    aux[mean_layout(st).nv:] = 1.0     # the sigma columns carry kappa |rho|
    A1, A0 = (Al @ sp.diags(aux)) / k0, Al @ sp.diags(1.0 - aux)
    v, kap = cp.Variable(prog.nv), cp.Parameter(nonneg=True)
    cons = [A[:neq] @ v == b[:neq], A0 @ v + kap * (A1 @ v) <= b[lin]]
    for blk in prog.rows.blocks:
        if blk.kind == "soc":
            r0 = neq + blk.row0
            cons.append(cp.SOC(b[r0] - A[r0] @ v, b[r0 + 1:r0 + blk.dim] - A[r0 + 1:r0 + blk.dim] @ v))
    pb = cp.Problem(cp.Minimize(0.5 * cp.quad_form(v, cp.psd_wrap(prog.P))), cons)
    out = []
    for e in eps_list:
        kap.value = chance_kappa(e)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            pb.solve(solver=cp.CLARABEL, **CONSTRAINED_TOLERANCES, static_regularization_constant=1e-12)
        out.append(float(pb.value) if pb.status == "optimal" else float("nan"))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--T", type=int, default=20)
    ap.add_argument("--eps", type=float, nargs="+", default=[1e-3, 1e-2, 0.05, 0.3])
    ap.add_argument("--skip-pool", action="store_true")
    args = ap.parse_args()
    cs = ConstrainedSettings.make(quick=False, T=args.T, lead_H=min(8, args.T))
    rows = {}
    ref, c, w = _timed(lambda: each(cs, args.eps))
    rows["each: solve_constrained per risk"] = {"cpu_s": round(c, 2), "wall_s": round(w, 2)}
    got, c, w = _timed(lambda: param(cs, args.eps))
    rows["param: one compiled program, kappa a Parameter"] = {
        "cpu_s": round(c, 2), "wall_s": round(w, 2),
        "max relative cost difference to each": float(np.nanmax(np.abs(np.subtract(got, ref)) / np.abs(ref)))}
    if not args.skip_pool:
        quick = ConstrainedSettings.make(quick=True)
        for workers in (1, 2):
            r, c, w = _timed(lambda: run_experiments(quick, workers=workers))
            rows[f"pool: quick grid, {workers} worker(s)"] = {
                "wall_s": round(w, 2), "cpu_s_points_total": r["timing"]["cpu_s_points_total"]}
    print(json.dumps({"T": args.T, "eps": args.eps, "cpus": os.cpu_count(),
                      "load_average_1min": round(os.getloadavg()[0], 2), "results": rows}, indent=1))


if __name__ == "__main__":
    main()
