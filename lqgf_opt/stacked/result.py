"""Result of one solve of the stacked program: J*, responses, N_0, P, timings."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..exceptions import SolverError
from .structure import StackedStructure

__all__ = ["StackedResult", "make_result", "check_solution", "kkt_residuals"]


@dataclass(frozen=True, eq=False)
class StackedResult:
    """The optimum of the stacked program, read off the optimal responses.

    Attributes
    ----------
    structure : StackedStructure
        Layout (columns, slabs) of the program that was solved.
    backend : str
        Modelling layer: ``"cvxpy"`` or ``"casadi"``.
    solver : str
        ``"clarabel"`` or the CasADi QP plugin used (e.g. ``"piqp"``).
    status : str
        The solver's own status string (always a success status here; a
        failed solve raises :class:`~lqgf_opt.SolverError` instead).
    cost : float
        J* of the program: the expected cost of the primitive columns
        (probes excluded).
    objective : float
        ``z' H z`` over all columns, probes included.
    build_s, solve_s : float
        Wall-clock seconds to build the program (assembly plus the modelling
        layer's compilation) and to solve it.
    iterations : int
        Solver iterations (0: Clarabel solved the equality-constrained QP by
        its initial KKT solve).
    residuals : dict
        ``solver_*``: what the solver reports; ``primal``: ||A z - b||_inf /
        (1 + ||b||_inf); ``stationarity``: ||2 H z + A' y||_inf / (1 + ||2 H
        z||_inf) with the solver's multipliers y, recomputed here.
    z : ndarray, shape (nz,)
        The stacked unknowns.
    Phi_x : ndarray, shape (T+1, n, Z)
        Response of x_t to every primitive zeta column (probe columns dropped).
    Phi_u : ndarray, shape (T, m, Z)
        Response of u_t to every primitive zeta column.
    N0_zeta : tuple of ndarray
        Per declared portion j: ``G_j' N_0 G_j`` (r_j x r_j), the optimal cost
        matrix of the portion's own columns; its trace is the portion's share
        of J*, Tr(N_0 hat-W).
    portion_cost : ndarray, shape (K,)
        ``trace(N0_zeta[j])``.
    N0 : ndarray, shape (K, n, n) or None
        Full N_0 of every portion (from the probes; None without probes).
    P : ndarray, shape (T+1, n, n) or None
        The program's own P_0..P_T (from the probes; None without probes).
    stats : dict
        Sizes and extra timings.
    """

    structure: StackedStructure
    backend: str
    solver: str
    status: str
    cost: float
    objective: float
    build_s: float
    solve_s: float
    iterations: int
    residuals: dict
    z: np.ndarray
    Phi_x: np.ndarray
    Phi_u: np.ndarray
    N0_zeta: tuple
    portion_cost: np.ndarray
    N0: np.ndarray | None
    P: np.ndarray | None
    stats: dict = field(default_factory=dict)

    @property
    def label(self) -> str:
        """``"backend/solver"``, e.g. ``"cvxpy/clarabel"``."""
        return f"{self.backend}/{self.solver}"

    def u_response(self, kind: str, index: int = 0) -> np.ndarray:
        """Optimal response of u_0..u_{T-1} to one primitive, shape (T, m, r).

        Parameters
        ----------
        kind : {"init", "unforecast", "noise", "portion"}
        index : int
            0 for init, t for tilde-w_t and v_t, the portion index j.

        Returns
        -------
        ndarray
            ``[t, :, i]`` is the response of u_t to the i-th standard-normal
            entry of the primitive (columns of its covariance square root).

        Raises
        ------
        ValidationError
            Unknown primitive.
        """
        return self.Phi_u[:, :, self.structure.primitive_columns(kind, index)].copy()

    def x_response(self, kind: str, index: int = 0) -> np.ndarray:
        """Optimal response of x_0..x_T to one primitive, shape (T+1, n, r).

        See :meth:`u_response`.
        """
        return self.Phi_x[:, :, self.structure.primitive_columns(kind, index)].copy()

    def record(self) -> dict[str, Any]:
        """JSON-ready summary: backend, solver, cost, status, timings, residuals, attempts."""
        def num(v):
            v = float(v)
            return v if np.isfinite(v) else None

        return {
            "backend": self.backend,
            "solver": self.solver,
            "cost": num(self.cost),
            "status": self.status,
            "build_s": num(self.build_s),
            "solve_s": num(self.solve_s),
            "iterations": int(self.iterations),
            "residuals": {k: (None if v is None else num(v)) for k, v in self.residuals.items()},
            "attempts": [str(a) for a in self.stats.get("attempts", [self.status])],
            "size": {k: v for k, v in self.stats.items() if isinstance(v, (int, bool))},
        }


def check_solution(z: np.ndarray, label: str) -> np.ndarray:
    """Raise :class:`SolverError` unless ``z`` is a finite vector."""
    z = np.asarray(z, dtype=float).ravel()
    if not np.all(np.isfinite(z)):
        raise SolverError(f"{label}: the solver reported success but returned a non-finite solution")
    return z


def kkt_residuals(
    A: sp.spmatrix, b: np.ndarray, H: sp.spmatrix, z: np.ndarray, y: np.ndarray | None
) -> dict[str, float | None]:
    """Recomputed primal and stationarity residuals of ``min z'Hz s.t. A z = b``.

    ``y`` are the multipliers in the convention ``2 H z + A' y = 0``.
    """
    r = A @ z - b
    primal = float(np.max(np.abs(r), initial=0.0) / (1.0 + np.max(np.abs(b), initial=0.0)))
    if y is None:
        return {"primal": primal, "stationarity": None}
    g = 2.0 * (H @ z)
    s = g + A.T @ np.asarray(y, dtype=float).ravel()
    stat = float(np.max(np.abs(s), initial=0.0) / (1.0 + np.max(np.abs(g), initial=0.0)))
    return {"primal": primal, "stationarity": stat}


def make_result(
    st: StackedStructure,
    z: np.ndarray,
    *,
    backend: str,
    solver: str,
    status: str,
    build_s: float,
    solve_s: float,
    iterations: int,
    residuals: dict,
    stats: dict | None = None,
) -> StackedResult:
    """Read J*, the responses, N_0 and P off a solution vector ``z``."""
    z = np.array(z, dtype=float)
    Phi_x_all, Phi_u_all = st.responses(z)
    Q, R = st.system.Q, st.system.R
    npr = st.n_primitive
    Phi_x = Phi_x_all[:, :, :npr]
    Phi_u = Phi_u_all[:, :, :npr]
    cost = float(np.einsum("tai,tab,tbi->", Phi_x, Q, Phi_x, optimize=True)
                 + np.einsum("tai,tab,tbi->", Phi_u, R, Phi_u, optimize=True))
    objective = float(np.einsum("tai,tab,tbi->", Phi_x_all, Q, Phi_x_all, optimize=True)
                      + np.einsum("tai,tab,tbi->", Phi_u_all, R, Phi_u_all, optimize=True))
    portions = st.groups_of("portion")
    order = np.argsort(st.group_ref[portions])
    portions = portions[order]
    N0_zeta = tuple(st.group_gram(Phi_x_all, Phi_u_all, portions))
    portion_cost = np.array([float(np.trace(M)) for M in N0_zeta])
    N0 = P = None
    if st.probes:
        g = st.groups_of("probe_n0")
        g = g[np.argsort(st.group_ref[g])]
        N0 = np.array(st.group_gram(Phi_x_all, Phi_u_all, g)).reshape(-1, st.n, st.n)
        g = st.groups_of("probe_p")
        g = g[np.argsort(st.group_ref[g])]
        P = np.array(st.group_gram(Phi_x_all, Phi_u_all, g)).reshape(-1, st.n, st.n)
    info = dict(st.summary())
    info.update(stats or {})
    for arr in (Phi_x, Phi_u, portion_cost, z):
        arr.setflags(write=False)
    return StackedResult(
        structure=st, backend=backend, solver=solver, status=status, cost=cost,
        objective=objective, build_s=float(build_s), solve_s=float(solve_s),
        iterations=int(iterations), residuals=dict(residuals), z=z,
        Phi_x=Phi_x, Phi_u=Phi_u, N0_zeta=N0_zeta, portion_cost=portion_cost,
        N0=N0, P=P, stats=info,
    )

