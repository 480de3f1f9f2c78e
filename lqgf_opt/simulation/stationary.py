"""Per-step cost of stationary policies: exact (Lyapunov) and by long simulation.

Exact.  Under a stationary linear policy (:func:`policy_gains`) the closed loop
is a time-invariant linear system driven by white noise.  At the start of
step t its state is ::

    z_t = [x_t, x-hat_{t|t-1}, hat-w_{t+j|t-1} for j = 0..D-2]

and the noise of step t is xi_t = [v_t, tilde-w_t, the portions revealed at t]
(independent, covariance blkdiag(V, tilde-W, hat-W^(l)...)).  Then
z_{t+1} = Phi z_t + Gamma xi_t and u_t = U_z z_t + U_xi xi_t; the stationary
covariance Z solves Z = Phi Z Phi' + Gamma Xi Gamma' (a discrete Lyapunov
equation, solvable because Phi is stable), and the per-step cost is
Tr(Q Z_xx) + Tr(R (U_z Z U_z' + U_xi Xi U_xi')).

Simulation.  ``replicas`` independent loops (seeded) run the online
controller against the plant.  Each discards a burn-in, then its measured
steps are cut into ``batches`` contiguous batches; the estimate is the mean
of all batch means and its standard error is their standard deviation over
sqrt(number of batches) (the method of batch means: batches much longer than
the loop's correlation time are nearly independent; the lag-1 correlation of
consecutive batch means is reported to check it).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import linalg as sla

from ..closed_form.stationary_controller import StationaryController, policy_gains
from ..exceptions import SolverError, ValidationError, missing_dependency
from .montecarlo.noise import psd_factors as psd_factor

__all__ = ["StationaryExactCost", "StationaryMonteCarlo", "exact_per_step", "closed_loop",
           "default_burn_in", "simulate_stationary", "default_stationary_policies", "MAX_JOINT_DIM"]

#: Largest joint-state dimension of the exact evaluation (a dense Lyapunov
#: solve of this size takes about a second and 70 MB).
MAX_JOINT_DIM = 1500

#: Burn-in: steps until the initial condition's effect on the covariance is
#: below this fraction (it decays like rho(Phi)^(2t)).
BURN_IN_TOL = 1e-8


@dataclass(frozen=True)
class StationaryExactCost:
    """Exact per-step cost of a stationary policy.

    Attributes
    ----------
    policy : str
    per_step : float
    state_cost, input_cost : float
        E[x' Q x] and E[u' R u] per step.
    radius : float
        Spectral radius of the closed loop Phi.
    """

    policy: str
    per_step: float
    state_cost: float
    input_cost: float
    radius: float


def closed_loop(solution, policy: str = "optimal"):
    """(Phi, Gamma, Xi, Uz, Uxi, name) of the closed loop under ``policy`` (see module docstring)."""
    s, fc = solution.system, solution.forecast
    n, k = s.n, s.k
    name, L, G, predict = policy_gains(solution, policy)
    D = G.shape[0]
    E = D - 1                                  # buffered blocks hat-w_{t+j|t-1}, j = 0..E-1
    nz = 2 * n + E * n
    lags = fc.lags.tolist()
    nxi = k + n + len(lags) * n
    if nz + nxi > MAX_JOINT_DIM:
        raise ValidationError(
            f"exact evaluation: the joint state has dimension {nz + nxi} > {MAX_JOINT_DIM} "
            f"(n = {n}, max lag {fc.max_lag}); use simulate_stationary() for this problem")
    # d_j = Db[j] z + Dr[j] xi, j = 0..D-1
    Db = np.zeros((D, n, nz))
    Dr = np.zeros((D, n, nxi))
    for j in range(E):
        Db[j][:, 2 * n + j * n: 2 * n + (j + 1) * n] = np.eye(n)
    for q, lag in enumerate(lags):
        Dr[lag][:, k + n + q * n: k + n + (q + 1) * n] = np.eye(n)
    LC = L @ s.C
    Hz = np.zeros((n, nz))
    Hz[:, :n] = LC
    Hz[:, n:2 * n] = np.eye(n) - LC
    Hxi = np.zeros((n, nxi))
    Hxi[:, :k] = L
    Uz = solution.K @ Hz - np.einsum("jmn,jnz->mz", G, Db)
    Uxi = solution.K @ Hxi - np.einsum("jmn,jnz->mz", G, Dr)
    Phi = np.zeros((nz, nz))
    Gam = np.zeros((nz, nxi))
    Phi[:n, :n] = s.A
    Phi[:n] += s.B @ Uz + Db[0]
    Gam[:n] += s.B @ Uxi + Dr[0]
    Gam[:n, k:k + n] += np.eye(n)
    Phi[n:2 * n] = s.A @ Hz + s.B @ Uz + (Db[0] if predict else 0.0)
    Gam[n:2 * n] = s.A @ Hxi + s.B @ Uxi + (Dr[0] if predict else 0.0)
    for j in range(E):
        rows = slice(2 * n + j * n, 2 * n + (j + 1) * n)
        Phi[rows] = Db[j + 1]
        Gam[rows] = Dr[j + 1]
    Xi = sla.block_diag(s.V, fc.unforecast, *fc.cov) if lags else sla.block_diag(s.V, fc.unforecast)
    return Phi, Gam, Xi, Uz, Uxi, name


def exact_per_step(solution, policy: str = "optimal") -> StationaryExactCost:
    """Exact per-step cost of a stationary policy, by the stationary Lyapunov equation.

    Parameters
    ----------
    solution : StationarySolution
    policy : str, default "optimal"
        See :class:`~lqgf_opt.closed_form.stationary_controller.StationaryController`.

    Returns
    -------
    StationaryExactCost

    Raises
    ------
    ValidationError
        Unknown policy, or a joint state larger than :data:`MAX_JOINT_DIM`.
    SolverError
        The closed loop is not stable (the per-step cost is infinite).

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, solve
    >>> sol = solve(LQGSystem.create(1, 1, 1, 1, 1, 0, 1, horizon="infinite"),
    ...             Forecast.window(1, horizon="infinite", H=3, gamma=0.5, alpha=1.0))
    >>> abs(exact_per_step(sol).per_step - sol.cost.per_step) < 1e-12
    True
    """
    Phi, Gam, Xi, Uz, Uxi, name = closed_loop(solution, policy)
    rho = float(np.max(np.abs(np.linalg.eigvals(Phi))))
    if rho >= 1.0:
        raise SolverError(f"policy {name!r}: the closed loop is unstable (spectral radius {rho:.6g}); "
                          "its per-step cost is infinite")
    Z = sla.solve_discrete_lyapunov(Phi, Gam @ Xi @ Gam.T)
    Z = 0.5 * (Z + Z.T)
    s = solution.system
    n = s.n
    xc = float(np.einsum("ij,ji->", s.Q, Z[:n, :n]))
    Su = Uz @ Z @ Uz.T + Uxi @ Xi @ Uxi.T
    uc = float(np.einsum("ij,ji->", s.R, Su))
    return StationaryExactCost(policy=name, per_step=xc + uc, state_cost=xc, input_cost=uc, radius=rho)


def default_stationary_policies(solution) -> list[str]:
    """optimal, classical, filter-only and truncated-1 .. truncated-(max lag + 1)."""
    names = ["optimal", "classical", "filter-only"]
    names += [f"truncated-{h}" for h in range(1, solution.forecast.max_lag + 2)]
    return names


def default_burn_in(solution, policy: str = "optimal") -> int:
    """Steps until rho(Phi)^(2t) <= BURN_IN_TOL, at least the forecast depth + 10."""
    Phi = closed_loop(solution, policy)[0]
    rho = float(np.max(np.abs(np.linalg.eigvals(Phi))))
    depth = solution.forecast.max_lag + 1
    if rho <= 0.0:
        return depth + 10
    if rho >= 1.0:
        raise SolverError(f"policy {policy!r}: the closed loop is unstable (spectral radius {rho:.6g})")
    return max(depth + 10, int(math.ceil(math.log(BURN_IN_TOL) / (2.0 * math.log(rho)))))


@dataclass(frozen=True)
class StationaryMonteCarlo:
    """Result of :func:`simulate_stationary`.

    Attributes
    ----------
    policy : str
    mean : float
        Estimated per-step cost (mean of the batch means).
    stderr : float
        Standard error from the batch means.
    ci95 : tuple of float
        mean -/+ t_{0.975, b-1} stderr, b = number of batch means.
    steps : int
        Measured steps per replica (after the burn-in).
    burn_in : int
        Discarded steps per replica.
    batches : int
        Batches per replica.
    replicas : int
    batch_length : int
    batch_lag1 : float
        Lag-1 correlation of consecutive batch means (near 0: batches independent).
    seed : int
    elapsed_s : float
    """

    policy: str
    mean: float
    stderr: float
    ci95: tuple[float, float]
    steps: int
    burn_in: int
    batches: int
    replicas: int
    batch_length: int
    batch_lag1: float
    seed: int
    elapsed_s: float

    def z_score(self, value: float) -> float:
        """(mean - value) / stderr."""
        return (self.mean - float(value)) / self.stderr if self.stderr > 0 else math.nan

    def to_json(self) -> dict[str, Any]:
        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {"policy": self.policy, "per_step": num(self.mean), "stderr": num(self.stderr),
                "ci95": [num(self.ci95[0]), num(self.ci95[1])], "steps": self.steps,
                "burn_in": self.burn_in, "batches": self.batches, "replicas": self.replicas,
                "batch_length": self.batch_length, "batch_lag1": num(self.batch_lag1),
                "seed": self.seed, "elapsed_s": self.elapsed_s,
                "method": "batch means over independent replicas after a burn-in"}


def _count(value: Any, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValidationError(f"{name}: must be an integer >= {minimum}, found {value!r}")
    return int(value)


def simulate_stationary(solution, policy: str = "optimal", *, steps: int = 20000, burn_in: int | None = None,
                        batches: int = 20, replicas: int = 32, seed: int = 0,
                        progress: bool | None = None) -> StationaryMonteCarlo:
    """Long closed-loop simulation of a stationary policy with the online controller.

    Parameters
    ----------
    solution : StationarySolution
    policy : str, default "optimal"
    steps : int
        Measured steps per replica (after the burn-in), a multiple of ``batches``
        is used (the remainder is dropped).
    burn_in : int, optional
        Discarded steps per replica; default :func:`default_burn_in`.
    batches : int, default 20
        Batches per replica (>= 2 in total over the replicas).
    replicas : int, default 32
        Independent loops, simulated together.
    seed : int, default 0
    progress : bool, optional
        tqdm bar on stderr (default: on a terminal for runs over a few seconds).

    Returns
    -------
    StationaryMonteCarlo

    Raises
    ------
    ValidationError
        Bad counts (the batch length must be at least 1).
    """
    steps = _count(steps, "steps", 1)
    batches = _count(batches, "batches", 1)
    replicas = _count(replicas, "replicas", 1)
    seed = _count(seed, "seed", 0)
    if batches * replicas < 2:
        raise ValidationError("batches * replicas must be at least 2 to estimate a standard error")
    blen = steps // batches
    if blen < 1:
        raise ValidationError(f"steps: {steps} steps cannot fill {batches} batches")
    ctrl = StationaryController(solution, policy)
    burn = default_burn_in(solution, ctrl.name) if burn_in is None else _count(burn_in, "burn_in", 0)
    s, fc = solution.system, solution.forecast
    n, Rn = s.n, replicas
    total = burn + blen * batches
    fx, fv, fw = (psd_factor(M[None])[0] for M in (s.X, s.V, fc.unforecast))
    fr = psd_factor(fc.cov) if fc.K else []
    Fr = sla.block_diag(*fr) if fr else np.zeros((0, 0))        # all portions in one draw
    lags = fc.lags
    D = ctrl.depth
    rng = np.random.Generator(np.random.SFC64(np.random.SeedSequence(seed)))
    x = rng.standard_normal((Rn, fx.shape[1])) @ fx.T
    future = np.zeros((Rn, D, n))                  # plant side: revealed portions of w_{t+j}
    sums = np.zeros((Rn, batches))                # per-batch sums: memory O(R b), any run length
    ctrl.reset(Rn)
    AT, BT, CT, Q, R = s.A.T, s.B.T, s.C.T, s.Q, s.R
    show = progress if progress is not None else (sys.stderr.isatty() and total * Rn > 5_000_000)
    bar = None
    if show:
        try:
            from tqdm import tqdm
        except ModuleNotFoundError:
            if progress:
                raise missing_dependency("tqdm", "progress") from None
        else:
            bar = tqdm(total=total, unit="step", desc=f"simulate {ctrl.name}", file=sys.stderr, leave=False)
    start = time.perf_counter()
    chunk = 256
    widths = (fv.shape[1], Fr.shape[1], fw.shape[1])
    for c0 in range(0, total, chunk):
        c1 = min(total, c0 + chunk)
        # one draw per chunk, in the fixed order (step, replica, [v | portions | tilde-w])
        z = rng.standard_normal((c1 - c0, Rn, sum(widths)))
        ev = z[..., : widths[0]] @ fv.T
        er = (z[..., widths[0]: widths[0] + widths[1]] @ Fr.T).reshape(c1 - c0, Rn, lags.size, n)
        ew = z[..., widths[0] + widths[1]:] @ fw.T
        for t in range(c0, c1):
            y = x @ CT + ev[t - c0]
            r = er[t - c0]
            if lags.size:
                future[:, (t + lags) % D] += r
            u = ctrl.step_leads(y, r)
            if t >= burn:
                sums[:, (t - burn) // blen] += np.sum((x @ Q) * x, axis=1) + np.sum((u @ R) * u, axis=1)
            slot = t % D
            x = x @ AT + u @ BT + future[:, slot] + ew[t - c0]
            future[:, slot] = 0.0
        if bar is not None:
            bar.update(c1 - c0)
    if bar is not None:
        bar.close()
    elapsed = time.perf_counter() - start
    bm = sums / blen
    flat = bm.reshape(-1)
    nb = flat.size
    mean = float(math.fsum(flat) / nb)
    se = float(np.std(flat, ddof=1) / math.sqrt(nb))
    if batches >= 3:
        a, b = bm[:, :-1].reshape(-1) - mean, bm[:, 1:].reshape(-1) - mean
        lag1 = float(np.dot(a, b) / math.sqrt(np.dot(a, a) * np.dot(b, b))) if np.dot(a, a) > 0 else math.nan
    else:
        lag1 = math.nan
    from scipy.special import stdtrit

    q = float(stdtrit(nb - 1, 0.975))
    return StationaryMonteCarlo(policy=ctrl.name, mean=mean, stderr=se, ci95=(mean - q * se, mean + q * se),
                                steps=blen * batches, burn_in=burn, batches=batches, replicas=Rn,
                                batch_length=blen, batch_lag1=lag1, seed=seed, elapsed_s=elapsed)
