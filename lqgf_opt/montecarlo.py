"""Seeded, vectorised Monte Carlo of the closed loop.

The true system is simulated for N trajectories::

    x_0 ~ N(0, X),  y_t = C_t x_t + v_t,  u_t = policy(...),
    x_{t+1} = A_t x_t + B_t u_t + tilde-w_t + sum_tau hat-w_t^(tau)

with x_0, every v_t, every tilde-w_t and every forecast portion hat-w_t^(tau)
sampled separately (through eigh-based square roots, so singular covariances
cost no random numbers).  A portion is handed to the policy at the step its
reveal schedule names (its tau, unless the policy asks otherwise, see
:mod:`lqgf_opt.policies`); the policy sees y_t and those portions, nothing else.

Random streams and determinism
------------------------------
Trajectories are grouped in fixed blocks of :data:`BLOCK`.  Block j draws from
two generators, ``Generator(SFC64(SeedSequence(seed, spawn_key=(j, s))))``:
s = 0 for x_0, v_t and tilde-w_t in time order, s = 1 for the portions in
reveal order (by tau, then rank, then t).  The numbers of a trajectory are thus
a function of (seed, block) alone, and every policy sees the same noise
realisations for the same seed (common random numbers).  A chunk is a whole
number of blocks; each block's statistics are computed on their own and
combined in block order with exactly rounded sums (:func:`math.fsum`), so the
chunk size and the number of worker processes change no bit of the result.
The last block is simulated in full; trajectories beyond N are discarded.

Two execution paths run the same plant: the generic one calls any
:class:`lqgf_opt.Policy` with arrays of shape (batch, .); the fast one runs a
:class:`~lqgf_opt.policies.LinearPolicy` directly on the block layout and is
used for built-in names and LinearPolicy objects (``fast=True``).  Both give
the same inputs to round-off (tested).
"""

from __future__ import annotations

import math
import os
import pickle
import sys
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .exceptions import DimensionError, ValidationError, missing_dependency
from .forecast import Forecast
from .policies import LinearPolicy, check_linear_policy, parse_policy_name, resolve_policy, reveal_schedule_of
from .system import LQGSystem

if TYPE_CHECKING:
    from .problem import Problem
    from .solution import Solution

__all__ = ["BLOCK", "MonteCarloResult", "Trajectories", "simulate", "psd_factor"]

#: Trajectories per random-stream block.  Part of the stream definition: changing it
#: changes the numbers drawn for a given seed.
BLOCK = 512

#: Default memory budget of one chunk's arrays, in bytes.
CHUNK_BYTES = 24 * 2**20

#: Runs of at least this many trajectory-steps show a progress bar on a terminal.
PROGRESS_MIN_STEPS = 5_000_000


# ---------------------------------------------------------------------- results
@dataclass(frozen=True, eq=False)
class Trajectories:
    """Recorded trajectories of the first samples.

    Attributes
    ----------
    x : ndarray, shape (r, T+1, n)
        States x_0..x_T.
    u : ndarray, shape (r, T, m)
        Inputs u_0..u_{T-1}.
    x_hat : ndarray, shape (r, T, n), or None
        The policy's estimate x-hat_t after the measurement update (None when
        the policy exposes no ``x_hat``).
    """

    x: np.ndarray
    u: np.ndarray
    x_hat: np.ndarray | None

    def to_json(self) -> dict[str, Any]:
        return {"x": self.x.tolist(), "u": self.u.tolist(),
                "x_hat": None if self.x_hat is None else self.x_hat.tolist()}


@dataclass(frozen=True, eq=False)
class MonteCarloResult:
    """Summary of a Monte Carlo run.

    Attributes
    ----------
    policy : str
    samples : int
        N, the number of trajectories.
    seed : int
    mean : float
        Sample mean of the trajectory cost J.
    stderr : float
        Standard error of ``mean``: sample standard deviation / sqrt(N) (nan for N = 1).
    ci95 : tuple of float
        mean -/+ t_{0.975, N-1} stderr (Student t; the cost is skewed, so this is
        an approximation that becomes exact as N grows).
    std : float
        Sample standard deviation of J.
    per_step : ndarray, shape (T+1,)
        Mean of x_t' Q_t x_t + u_t' R_t u_t at each step (x_T' Q_T x_T at T).
    per_step_stderr : ndarray, shape (T+1,)
    anticipative : bool
        The policy received some portion before its reveal time (a bound, not a
        causal policy).
    path : str
        ``"fast"`` (vectorised linear policy) or ``"generic"`` (Policy protocol).
    chunk, workers, block : int
        Trajectories per chunk, worker processes, trajectories per stream block.
    elapsed_s : float
        Wall-clock time of the simulation.
    trajectories : Trajectories or None
    """

    policy: str
    samples: int
    seed: int
    mean: float
    stderr: float
    ci95: tuple[float, float]
    std: float
    per_step: np.ndarray
    per_step_stderr: np.ndarray
    anticipative: bool
    path: str
    chunk: int
    workers: int
    block: int
    elapsed_s: float
    trajectories: Trajectories | None = field(default=None)

    def z_score(self, value: float) -> float:
        """(mean - value) / stderr."""
        return (self.mean - float(value)) / self.stderr

    def agrees_with(self, value: float, n_se: float = 4.0) -> bool:
        """True when |mean - value| <= n_se standard errors.

        Examples
        --------
        >>> from lqgf_opt import load_problem, solve  # doctest: +SKIP
        >>> res = simulate(load_problem("examples/robot.json"), samples=20000, seed=1)  # doctest: +SKIP
        >>> res.agrees_with(solve(load_problem("examples/robot.json")).cost.total)  # doctest: +SKIP
        True
        """
        if not math.isfinite(self.stderr):
            return False
        return abs(self.mean - float(value)) <= n_se * self.stderr

    def to_json(self, *, per_step: bool = True) -> dict[str, Any]:
        """JSON-ready dict (nan becomes None)."""
        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        out: dict[str, Any] = {
            "policy": self.policy, "samples": self.samples, "seed": self.seed,
            "mean": num(self.mean), "stderr": num(self.stderr),
            "ci95": [num(self.ci95[0]), num(self.ci95[1])], "std": num(self.std),
            "anticipative": self.anticipative, "path": self.path, "chunk": self.chunk,
            "workers": self.workers, "block": self.block, "elapsed_s": self.elapsed_s,
            "trajectory_steps_per_s": (self.samples * (len(self.per_step) - 1) / self.elapsed_s
                                       if self.elapsed_s > 0 else None),
        }
        if per_step:
            out["per_step"] = [num(v) for v in self.per_step]
            out["per_step_stderr"] = [num(v) for v in self.per_step_stderr]
        if self.trajectories is not None:
            out["trajectories"] = self.trajectories.to_json()
        return out


# ---------------------------------------------------------------------- noise plan
def psd_factor(M: np.ndarray) -> list[np.ndarray]:
    """Square-root factors F_j with F_j F_j' = M_j for a stack of PSD matrices.

    Eigenvalues at or below n * eps * (largest eigenvalue) are dropped, so F_j
    has as many columns as M_j's numerical rank (possibly none).

    Parameters
    ----------
    M : ndarray, shape (N, n, n)

    Returns
    -------
    list of ndarray, shapes (n, r_j)

    Examples
    --------
    >>> F = psd_factor(np.array([[[4.0, 0.0], [0.0, 0.0]]]))[0]
    >>> F.shape, float(abs(F[0, 0]))
    ((2, 1), 2.0)
    """
    M = np.asarray(M, dtype=float)
    if M.shape[0] == 0:
        return []
    sym = 0.5 * (M + np.swapaxes(M, 1, 2))
    w, U = np.linalg.eigh(sym)
    n = M.shape[1]
    out = []
    for wj, Uj in zip(w, U):
        top = max(float(wj[-1]), 0.0)
        keep = wj > n * np.finfo(float).eps * top
        out.append(np.ascontiguousarray(Uj[:, keep] * np.sqrt(wj[keep])))
    return out


@dataclass
class _Plan:
    """Everything the plant needs, independent of the policy (picklable)."""

    T: int
    n: int
    m: int
    k: int
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    FX: np.ndarray
    Fv: list
    Fw: list
    qm: list                 # main-stream rows drawn at step t
    port_t: np.ndarray       # (K,) disturbance index of each portion
    port_tau: np.ndarray
    port_rank: np.ndarray
    groups: list             # per tau: list of (rows slice start, r, idx (Kg,), F (Kg, n, r))
    qf: list                 # portion-stream rows drawn for reveal step tau

    @classmethod
    def build(cls, system: LQGSystem, forecast: Forecast) -> "_Plan":
        T, n = system.T, system.n
        FX = psd_factor(np.asarray(system.X)[None])[0]
        Fv = psd_factor(np.asarray(system.V[:T]))
        Fw = psd_factor(np.asarray(forecast.unforecast))
        qm = [Fv[t].shape[1] + Fw[t].shape[1] + (FX.shape[1] if t == 0 else 0) for t in range(T)]
        Fp = psd_factor(np.asarray(forecast.cov))
        rank = np.array([f.shape[1] for f in Fp], dtype=np.int64)
        groups: list = [[] for _ in range(T)]
        qf = [0] * T
        for tau in range(T):
            idx = np.nonzero((forecast.tau == tau) & (rank > 0))[0]
            row = 0
            for r in np.unique(rank[idx]).tolist():
                sel = idx[rank[idx] == r]          # sorted by t within the rank
                F = np.stack([Fp[j] for j in sel.tolist()])
                groups[tau].append((row, int(r), sel, F))
                row += int(r) * sel.size
            qf[tau] = row
        return cls(
            T=T, n=n, m=system.m, k=system.k, A=np.array(system.A), B=np.array(system.B),
            C=np.array(system.C[:T]), Q=np.array(system.Q), R=np.array(system.R),
            FX=FX, Fv=Fv, Fw=Fw, qm=qm, port_t=np.array(forecast.t), port_tau=np.array(forecast.tau),
            port_rank=rank, groups=groups, qf=qf,
        )


def _quad(M: np.ndarray, z: np.ndarray) -> np.ndarray:
    """z' M z per trajectory for z of shape (nb, n, b): (nb, b)."""
    return np.sum(z * (M @ z), axis=1)


class _Plant:
    """The true system for one chunk of blocks, in layout (blocks, dim, BLOCK)."""

    def __init__(self, plan: _Plan, schedule: np.ndarray, seed: int, first_block: int, nb: int):
        self.plan = plan
        self.nb = nb
        self.gm = [np.random.Generator(np.random.SFC64(np.random.SeedSequence(seed, spawn_key=(j, 0))))
                   for j in range(first_block, first_block + nb)]
        self.gf = [np.random.Generator(np.random.SFC64(np.random.SeedSequence(seed, spawn_key=(j, 1))))
                   for j in range(first_block, first_block + nb)]
        self.sched = schedule
        self.anticipative = bool(np.any(schedule < plan.port_tau))
        draw = np.zeros_like(plan.port_tau) if self.anticipative else plan.port_tau
        self.D = int(np.max(plan.port_t - draw)) + 1 if plan.port_t.size else 1
        self.Tacc = np.zeros((nb, self.D, plan.n, BLOCK))
        self.bufm = np.empty((nb, max(max(plan.qm), 1), BLOCK))
        self.buff = np.empty((nb, max(max(plan.qf), 1), BLOCK))
        self.pending: dict[int, dict[int, np.ndarray | None]] = {}
        # zero-rank portions are handed in as zeros (None) at their scheduled step
        self.zero_at: list[list[int]] = [[] for _ in range(plan.T)]
        for j in np.nonzero(plan.port_rank == 0)[0].tolist():
            self.zero_at[int(schedule[j])].append(int(plan.port_t[j]))
        self.x = np.zeros((nb, plan.n, BLOCK))

    def _fill(self, gens, buf, q):
        for j, g in enumerate(gens):
            g.standard_normal(out=buf[j, :q])
        return buf[:, :q]

    def _portions(self, tau: int, now: int, rev: dict) -> None:
        """Draw the portions revealed at ``tau`` (at step ``now``) into Tacc and the reveal maps."""
        plan = self.plan
        q = plan.qf[tau]
        if q == 0:
            return
        Z = self._fill(self.gf, self.buff, q)
        nb = self.nb
        for row, r, idx, F in plan.groups[tau]:
            P = F @ Z[:, row:row + r * idx.size].reshape(nb, idx.size, r, BLOCK)   # (nb, Kg, n, b)
            for j, k in enumerate(idx.tolist()):
                val = P[:, j]
                i = int(plan.port_t[k])
                self.Tacc[:, i % self.D] += val
                s = int(self.sched[k])
                target = rev if s == now else self.pending.setdefault(s, {})
                prev = target.get(i)
                target[i] = val if prev is None else prev + val

    def begin(self, t: int) -> tuple[np.ndarray, dict]:
        """Draw step t's noise; return y_t and the portions handed to the policy at t."""
        plan = self.plan
        Zm = self._fill(self.gm, self.bufm, plan.qm[t]) if plan.qm[t] else None
        row = 0
        if t == 0:
            rX = plan.FX.shape[1]
            if rX:
                self.x = plan.FX @ Zm[:, :rX]
            row = rX
        rv = plan.Fv[t].shape[1]
        y = plan.C[t] @ self.x
        if rv:
            y += plan.Fv[t] @ Zm[:, row:row + rv]
        self._zw = Zm[:, row + rv:row + rv + plan.Fw[t].shape[1]] if plan.Fw[t].shape[1] else None
        rev: dict[int, np.ndarray | None] = self.pending.pop(t, {})
        if self.anticipative:
            if t == 0:
                for tau in range(plan.T):
                    self._portions(tau, 0, rev)
        else:
            self._portions(t, t, rev)
        for i in self.zero_at[t]:
            rev.setdefault(i, None)
        return y, rev

    def end(self, t: int, u: np.ndarray) -> np.ndarray:
        """Apply u_t; return the stage cost (nb, b) and advance x."""
        plan = self.plan
        x = self.x
        cost = _quad(plan.Q[t], x) + _quad(plan.R[t], u)
        slot = t % self.D
        xn = plan.A[t] @ x + plan.B[t] @ u + self.Tacc[:, slot]
        if self._zw is not None:
            xn += plan.Fw[t] @ self._zw
        self.Tacc[:, slot] = 0.0
        self.x = xn
        return cost


# ---------------------------------------------------------------------- controllers
class _FastLinear:
    """A LinearPolicy on the block layout."""

    def __init__(self, lp: LinearPolicy):
        sysm, fc = lp.system, lp.forecast
        self.T, self.n, self.m = sysm.T, sysm.n, sysm.m
        self.C = np.array(sysm.C[: sysm.T])
        self.A, self.B = np.array(sysm.A), np.array(sysm.B)
        self.L, self.K, self.predict = np.array(lp.L), np.array(lp.K), lp.predict
        sched = np.asarray(lp.schedule)
        self.D = int(np.max(fc.t - sched)) + 1 if fc.K else 1
        first = np.full(self.T, self.T, dtype=np.int64)      # first step anything of w_i is seen
        np.minimum.at(first, np.asarray(fc.t), sched)
        n, m, D = self.n, self.m, self.D
        self.G: list[np.ndarray | None] = [None] * self.T
        for t, i, G in zip(lp.ff_t.tolist(), lp.ff_i.tolist(), lp.ff_gain):
            if first[i] > t:
                continue  # nothing of w_i seen yet: d_{i|t} = 0
            if self.G[t] is None:
                self.G[t] = np.zeros((m, D * n))
            s = i % D
            self.G[t][:, s * n:(s + 1) * n] += G
        self.x_hat = None

    def reset(self, nb: int) -> None:
        self.nb = nb
        self.p = np.zeros((nb, self.n, BLOCK))
        self.V = np.zeros((nb, self.D, self.n, BLOCK))

    def step(self, t: int, y: np.ndarray, rev: dict) -> np.ndarray:
        V, D = self.V, self.D
        for i, val in rev.items():
            if val is not None:
                V[:, i % D] += val
        p = self.p
        xh = p + self.L[t] @ (y - self.C[t] @ p)
        u = self.K[t] @ xh
        if self.G[t] is not None:
            u -= self.G[t] @ V.reshape(self.nb, D * self.n, BLOCK)
        pn = self.A[t] @ xh + self.B[t] @ u
        if self.predict:
            pn += V[:, t % D]
        V[:, t % D] = 0.0
        self.p, self.x_hat = pn, xh
        return u

    def estimate(self) -> np.ndarray | None:
        return self.x_hat


class _Generic:
    """Adapter from the block layout to the Policy protocol's (batch, .) arrays."""

    def __init__(self, policy: Any, name: str, n: int, m: int, k: int):
        self.policy, self.name = policy, name
        self.n, self.m, self.k = n, m, k

    def reset(self, nb: int) -> None:
        self.nb = nb
        self.batch = nb * BLOCK
        self.policy.reset(self.batch)

    def step(self, t: int, y: np.ndarray, rev: dict) -> np.ndarray:
        nb, batch, n, m = self.nb, self.batch, self.n, self.m
        Y = y.transpose(0, 2, 1).reshape(batch, self.k)
        handed = {}
        for i, val in sorted(rev.items()):
            handed[i] = np.zeros((batch, n)) if val is None else val.transpose(0, 2, 1).reshape(batch, n)
        u = self.policy.step(Y, handed)
        try:
            arr = np.asarray(u, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValidationError(f"policy {self.name!r}: step {t} returned u that is not numeric ({exc})") from None
        if arr.shape != (batch, m):
            raise DimensionError(
                f"policy {self.name!r}: step {t} returned u of shape {arr.shape}; "
                f"expected ({batch}, {m}) = (batch, m)"
            )
        if not np.all(np.isfinite(arr)):
            raise ValidationError(f"policy {self.name!r}: step {t} returned u with NaN or inf")
        return np.ascontiguousarray(arr.reshape(nb, BLOCK, m).transpose(0, 2, 1))

    def estimate(self) -> np.ndarray | None:
        xh = getattr(self.policy, "x_hat", None)
        if xh is None:
            return None
        arr = np.asarray(xh, dtype=float)
        if arr.shape != (self.batch, self.n):
            return None
        return arr.reshape(self.nb, BLOCK, self.n).transpose(0, 2, 1)


# ---------------------------------------------------------------------- one chunk
def _flat(a: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """Rows lo..hi-1 (chunk-local trajectory index) of an array (nb, dim, BLOCK)."""
    nb, dim, b = a.shape
    return a.transpose(0, 2, 1).reshape(nb * b, dim)[lo:hi]


def _run_chunk(payload: dict, first_block: int, nb: int) -> dict:
    plan: _Plan = payload["plan"]
    T = plan.T
    if payload["kind"] == "fast":
        ctrl = _FastLinear(payload["linear"])
    else:
        ctrl = _Generic(payload["policy"], payload["name"], plan.n, plan.m, plan.k)
    plant = _Plant(plan, payload["schedule"], payload["seed"], first_block, nb)
    ctrl.reset(nb)
    samples, record = payload["samples"], payload["record"]
    start = first_block * BLOCK
    rec_hi = max(0, min(record, start + nb * BLOCK) - start)
    rec = None
    if rec_hi:
        rec = {"x": np.empty((rec_hi, T + 1, plan.n)), "u": np.empty((rec_hi, T, plan.m)),
               "x_hat": np.empty((rec_hi, T, plan.n)), "has_xhat": True}
    costs = np.empty((nb, T + 1, BLOCK))
    total = np.zeros((nb, BLOCK))
    for t in range(T):
        y, rev = plant.begin(t)
        u = ctrl.step(t, y, rev)
        if rec is not None:
            rec["x"][:, t] = _flat(plant.x, 0, rec_hi)
            rec["u"][:, t] = _flat(u, 0, rec_hi)
            xh = ctrl.estimate()
            if xh is None:
                rec["has_xhat"] = False
            else:
                rec["x_hat"][:, t] = _flat(xh, 0, rec_hi)
        c = plant.end(t, u)
        costs[:, t] = c
        total += c
    c = _quad(plan.Q[T], plant.x)
    costs[:, T] = c
    total += c
    if rec is not None:
        rec["x"][:, T] = _flat(plant.x, 0, rec_hi)
    # per-block statistics on the valid trajectories, each block on its own
    cnt = np.empty(nb, dtype=np.int64)
    s1 = np.empty(nb)
    m2 = np.empty(nb)
    s1t = np.empty((nb, T + 1))
    m2t = np.empty((nb, T + 1))
    for j in range(nb):
        nv = min(BLOCK, samples - (first_block + j) * BLOCK)
        J = np.ascontiguousarray(total[j, :nv])
        cnt[j] = nv
        s1[j] = J.sum()
        m2[j] = np.sum((J - s1[j] / nv) ** 2)
        ct = np.ascontiguousarray(costs[j, :, :nv])
        s1t[j] = ct.sum(axis=1)
        m2t[j] = np.sum((ct - (s1t[j] / nv)[:, None]) ** 2, axis=1)
    return {"first": first_block, "cnt": cnt, "s1": s1, "m2": m2, "s1t": s1t, "m2t": m2t, "rec": rec}


_WORKER_PAYLOAD: dict | None = None


def _worker_init(blob: bytes) -> None:
    global _WORKER_PAYLOAD
    _WORKER_PAYLOAD = pickle.loads(blob)


def _worker_chunk(first_block: int, nb: int) -> dict:
    assert _WORKER_PAYLOAD is not None  # set by _worker_init (internal invariant, not validation)
    return _run_chunk(_WORKER_PAYLOAD, first_block, nb)


# ---------------------------------------------------------------------- driver
def _check_count(value: Any, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValidationError(f"{name}: expected an integer, found {value!r}")
    if value < minimum:
        raise ValidationError(f"{name}: must be at least {minimum}, found {value}")
    return int(value)


def _source(source: Any) -> tuple[LQGSystem, Forecast, "Solution | None"]:
    from .problem import Problem
    from .solution import Solution

    if isinstance(source, Solution):
        return source.system, source.forecast, source
    if isinstance(source, Problem):
        return source.system, source.forecast, None
    if isinstance(source, tuple) and len(source) == 2 and isinstance(source[0], LQGSystem) \
            and isinstance(source[1], Forecast):
        source[1].check_against(source[0].T, source[0].n)
        return source[0], source[1], None
    raise ValidationError(
        f"source: expected a Problem, a Solution or a (LQGSystem, Forecast) pair, found {type(source).__name__}"
    )


def _bytes_per_trajectory(plan: _Plan, depth_truth: int, depth_view: int) -> int:
    n, k, m = plan.n, plan.k, plan.m
    floats = ((plan.T + 2) + (depth_truth + depth_view) * n * 2 + max(plan.qm) + max(plan.qf)
              + 8 * n + 3 * k + 3 * m)
    return 8 * floats


def _t_quantile(df: int) -> float:
    """The 0.975 quantile of Student's t with ``df`` degrees of freedom."""
    from scipy.special import stdtrit

    return float(stdtrit(df, 0.975))


def simulate(
    source: "Problem | Solution | tuple[LQGSystem, Forecast]",
    policy: Any = "optimal",
    *,
    samples: int,
    seed: int | None = None,
    chunk: int | None = None,
    workers: int = 1,
    record: int = 0,
    progress: bool | None = None,
    fast: bool = True,
) -> MonteCarloResult:
    """Simulate N closed-loop trajectories of the true system under a policy.

    Parameters
    ----------
    source : Problem, Solution or (LQGSystem, Forecast)
        The problem.  A Solution avoids re-solving for built-in policies.
    policy : str, LinearPolicy or Policy, default "optimal"
        A built-in name (see :mod:`lqgf_opt.policies`), a LinearPolicy, or any
        object implementing the Policy protocol.
    samples : int
        N >= 1.
    seed : int, optional
        Non-negative seed; None draws fresh entropy (reported in the result).
    chunk : int, optional
        Trajectories simulated together, rounded up to whole blocks of
        :data:`BLOCK`; default: as many blocks as fit :data:`CHUNK_BYTES`.
        Does not change the result.
    workers : int, default 1
        Worker processes (spawned; the policy must be picklable).  Does not
        change the result.
    record : int, default 0
        Record states, inputs and estimates of the first ``record`` samples.
    progress : bool, optional
        Show a tqdm progress bar on stderr.  Default: only when stderr is a
        terminal and the run has at least :data:`PROGRESS_MIN_STEPS`
        trajectory-steps.
    fast : bool, default True
        Use the vectorised path for linear policies.  The generic path calls
        ``reset``/``step`` of the runnable policy instead; the batch passed to
        ``reset`` is a whole number of blocks, so it can exceed N.

    Returns
    -------
    MonteCarloResult

    Raises
    ------
    ValidationError
        samples < 1, a bad seed/chunk/workers/record, an unknown policy name,
        a bad reveal schedule, a non-picklable policy with workers > 1, or a
        non-finite input from the policy.
    DimensionError
        The policy returned u of the wrong shape (the message names the step).
    MissingDependencyError
        ``progress=True`` without tqdm.

    Examples
    --------
    >>> from lqgf_opt import load_problem
    >>> res = simulate(load_problem("examples/scalar_R1.json"), samples=2000, seed=0)  # doctest: +SKIP
    >>> res.mean, res.stderr  # doctest: +SKIP
    """
    samples = _check_count(samples, "samples", 1)
    workers = _check_count(workers, "workers", 1)
    record = _check_count(record, "record", 0)
    if record > samples:
        raise ValidationError(f"record: cannot exceed samples={samples}, found {record}")
    if seed is None:
        seed = int(np.random.SeedSequence().entropy)
    seed = _check_count(seed, "seed", 0)
    system, forecast, solution = _source(source)
    if solution is None and isinstance(policy, str):
        from .solver import solve

        parse_policy_name(policy)  # a bad name fails before the solve
        solution = solve(system, forecast)
    name, runnable, linear = resolve_policy(policy, solution, runnable=not fast)
    if linear is not None:
        check_linear_policy(linear, system, forecast)
    plan = _Plan.build(system, forecast)
    if fast and linear is not None:
        schedule = np.array(linear.schedule)
        payload = {"kind": "fast", "linear": linear}
        path = "fast"
    else:
        if runnable is None:
            runnable = resolve_policy(policy, solution)[1]
        schedule = reveal_schedule_of(runnable, forecast, f"policy {name!r}")
        payload = {"kind": "generic", "policy": runnable, "name": name}
        path = "generic"
    payload.update(plan=plan, schedule=schedule, seed=seed, samples=samples, record=record)
    anticipative = bool(np.any(schedule < forecast.tau))

    nblocks = -(-samples // BLOCK)
    if chunk is None:
        draw = np.zeros_like(forecast.tau) if anticipative else forecast.tau
        dt = int(np.max(forecast.t - draw)) + 1 if forecast.K else 1
        dv = int(np.max(forecast.t - schedule)) + 1 if forecast.K else 1
        per_block = _bytes_per_trajectory(plan, dt, dv) * BLOCK
        cb = max(1, CHUNK_BYTES // per_block)
        cb = min(cb, -(-nblocks // workers))
    else:
        cb = -(-_check_count(chunk, "chunk", 1) // BLOCK)
    tasks = [(b0, min(cb, nblocks - b0)) for b0 in range(0, nblocks, cb)]

    show = progress
    if show is None:
        show = samples * system.T >= PROGRESS_MIN_STEPS and sys.stderr.isatty()
    bar = None
    if show:
        try:
            from tqdm import tqdm
        except ImportError:
            if progress:
                raise missing_dependency("tqdm", "progress") from None
        else:
            bar = tqdm(total=samples, unit="traj", desc=f"simulate {name}", file=sys.stderr, leave=False)

    t0 = time.perf_counter()
    results: list[dict] = []
    try:
        if workers == 1 or len(tasks) == 1:
            for b0, nb in tasks:
                results.append(_run_chunk(payload, b0, nb))
                if bar is not None:
                    bar.update(min(samples, (b0 + nb) * BLOCK) - b0 * BLOCK)
        else:
            results = _run_parallel(payload, tasks, workers, samples, bar, name)
    finally:
        if bar is not None:
            bar.close()
    elapsed = time.perf_counter() - t0
    return _combine(results, name, samples, seed, anticipative, path, cb * BLOCK,
                    workers, elapsed, system.T, record)


def _run_parallel(payload: dict, tasks: list, workers: int, samples: int, bar: Any, name: str) -> list[dict]:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    try:
        blob = pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception as exc:  # noqa: BLE001 - any pickling failure means "not picklable"
        raise ValidationError(
            f"policy {name!r}: cannot be sent to worker processes ({type(exc).__name__}: {exc}); use workers=1"
        ) from None
    ctx = multiprocessing.get_context("spawn")
    results = []
    with ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=ctx,
                             initializer=_worker_init, initargs=(blob,)) as ex:
        futs = [ex.submit(_worker_chunk, b0, nb) for b0, nb in tasks]
        try:
            for fut in as_completed(futs):
                res = fut.result()
                results.append(res)
                if bar is not None:
                    b0, nb = res["first"], res["cnt"].size
                    bar.update(min(samples, (b0 + nb) * BLOCK) - b0 * BLOCK)
        except BaseException:
            for f in futs:
                f.cancel()
            raise
    return results


def _combine(results, name, samples, seed, anticipative, path, chunk, workers, elapsed, T, record):
    results = sorted(results, key=lambda r: r["first"])
    cnt = np.concatenate([r["cnt"] for r in results]).astype(float)
    s1 = np.concatenate([r["s1"] for r in results])
    m2 = np.concatenate([r["m2"] for r in results])
    s1t = np.concatenate([r["s1t"] for r in results])
    m2t = np.concatenate([r["m2t"] for r in results])
    N = samples
    mean = math.fsum(s1.tolist()) / N
    # Chan et al.: M2 = sum of block M2 + sum n_b (mean_b - mean)^2
    M2 = math.fsum(m2.tolist()) + math.fsum((cnt * (s1 / cnt - mean) ** 2).tolist())
    mt = np.array([math.fsum(col) / N for col in s1t.T.tolist()])
    M2t = np.array([math.fsum(a) + math.fsum(b) for a, b in
                    zip(m2t.T.tolist(), (cnt[:, None] * (s1t / cnt[:, None] - mt) ** 2).T.tolist())])
    if N > 1:
        std = math.sqrt(M2 / (N - 1))
        se = std / math.sqrt(N)
        se_t = np.sqrt(M2t / (N - 1) / N)
        q = _t_quantile(N - 1)
        ci = (mean - q * se, mean + q * se)
    else:
        std = se = float("nan")
        se_t = np.full(T + 1, np.nan)
        ci = (float("nan"), float("nan"))
    traj = None
    if record:
        recs = [r["rec"] for r in results if r["rec"] is not None]
        has_xhat = all(r["has_xhat"] for r in recs)
        traj = Trajectories(
            x=np.concatenate([r["x"] for r in recs])[:record],
            u=np.concatenate([r["u"] for r in recs])[:record],
            x_hat=np.concatenate([r["x_hat"] for r in recs])[:record] if has_xhat else None,
        )
    return MonteCarloResult(
        policy=name, samples=N, seed=seed, mean=mean, stderr=se, ci95=ci, std=std,
        per_step=mt, per_step_stderr=se_t, anticipative=anticipative, path=path,
        chunk=chunk, workers=workers, block=BLOCK, elapsed_s=elapsed, trajectories=traj,
    )
