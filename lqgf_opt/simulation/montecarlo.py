"""Seeded, vectorised Monte Carlo of the closed loop.

The true system is simulated for N trajectories::

    x_0 ~ N(0, X),  y_t = C_t x_t + v_t,  u_t = policy(...),
    x_{t+1} = A_t x_t + B_t u_t + tilde-w_t + sum_tau hat-w_t^(tau)

with x_0, every v_t, every tilde-w_t and every forecast portion hat-w_t^(tau)
sampled separately (through eigh-based square roots, so singular covariances
cost no random numbers).  A portion is handed to the policy at the step its
reveal schedule names (its tau, unless the policy asks otherwise, see
:mod:`lqgf_opt.simulation.policies`); the policy sees y_t and those portions, nothing else.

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

Two execution paths draw the same numbers in the same order: the generic one
calls any :class:`lqgf_opt.Policy` with arrays of shape (batch, .); the fast
one fuses a :class:`~lqgf_opt.simulation.policies.LinearPolicy` and the plant into two
small matrix products per step on the block layout and is used for built-in
names and LinearPolicy objects (``fast=True``).  Both give the same inputs to
round-off (tested).  The speed is bound by normal random-number generation
(about 3/4 of the time; see benchmarks/bench_montecarlo.py).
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

from ..exceptions import DimensionError, LqgfError, ValidationError, missing_dependency
from ..model.forecast import Forecast
from .policies import LinearPolicy, check_linear_policy, parse_policy_name, resolve_policy, reveal_schedule_of
from ..model.system import LQGSystem

if TYPE_CHECKING:
    from ..model.problem import Problem
    from ..closed_form.solution import Solution

__all__ = ["BLOCK", "MonteCarloResult", "Trajectories", "simulate", "psd_factor"]

#: Trajectories per random-stream block.  Part of the stream definition: changing it
#: changes the numbers drawn for a given seed.
BLOCK = 512

#: Default memory budget of one chunk's arrays, in bytes (approximate).
CHUNK_BYTES = 8 * 2**20

#: Default upper bound on the blocks of one chunk (larger chunks gain nothing, see
#: benchmarks/bench_montecarlo.py).
MAX_CHUNK_BLOCKS = 16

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
        """(mean - value) / stderr (nan for N = 1; 0 or +-inf when stderr is 0)."""
        diff = self.mean - float(value)
        if self.stderr == 0.0:
            return 0.0 if diff == 0.0 else math.copysign(math.inf, diff)
        return diff / self.stderr

    def agrees_with(self, value: float, n_se: float = 4.0) -> bool:
        """True when |mean - value| <= n_se standard errors.

        Parameters
        ----------
        value : float
            The expected cost to test, e.g. the exact cost of the policy.
        n_se : float, default 4.0

        Returns
        -------
        bool
            False when the standard error is undefined (N = 1).

        Examples
        --------
        >>> from lqgf_opt import LQGSystem, Forecast, solve
        >>> sol = solve(LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=5), Forecast.preview(1, horizon=5, H=2))
        >>> res = simulate(sol, samples=20000, seed=1)
        >>> res.agrees_with(sol.cost.total), res.agrees_with(sol.cost.classical)
        (True, False)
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


# ---------------------------------------------------------------------- fast path
class _FastLinear:
    """A LinearPolicy and the plant fused on the block layout.

    Per block the state is S = [x | x-hat_{t|t-1} | u | noise of the step]
    (rows) plus a ring R of the d_{i|t} the policy has been handed (slot
    i mod D).  A step is two small matrix products: u = Ua_t S - G_t R, then
    [x_{t+1} - d_t; x-hat_{t+1|t} - [predict] d_t; F_Q' x_t; F_R' u_t] = M_t S,
    where F_Q F_Q' = Q_t and F_R F_R' = R_t give the stage cost as a sum of
    squares.  Random numbers are drawn exactly as the generic plant draws them.
    """

    def __init__(self, lp: LinearPolicy, plan: _Plan):
        sysm, fc = lp.system, lp.forecast
        T, n, m, k = plan.T, plan.n, plan.m, plan.k
        self.plan = plan
        sched = np.asarray(lp.schedule)
        self.sched = sched
        self.anticipative = bool(np.any(sched < plan.port_tau))
        self.D = D = int(np.max(fc.t - sched)) + 1 if fc.K else 1
        self.predict = lp.predict
        base = 2 * n + m                        # rows of x, x-hat pred, u
        self.base = base
        first = np.full(T, T, dtype=np.int64)   # first step anything of w_i is handed in
        np.minimum.at(first, np.asarray(fc.t), sched)
        self.G: list[np.ndarray | None] = [None] * T
        for t, i, G in zip(lp.ff_t.tolist(), lp.ff_i.tolist(), lp.ff_gain):
            if first[i] > t:
                continue  # nothing of w_i handed in yet: d_{i|t} = 0
            if self.G[t] is None:
                self.G[t] = np.zeros((m, D * n))
            s = i % D
            self.G[t][:, s * n:(s + 1) * n] += G
        FQ = psd_factor(np.asarray(sysm.Q))
        FR = psd_factor(np.asarray(sysm.R))
        self.FQT = np.ascontiguousarray(FQ[T].T)
        self.Ua, self.M, self.Hx, self.cols = [], [], [], []
        eye = np.eye(n)
        for t in range(T):
            rv, rw = plan.Fv[t].shape[1], plan.Fw[t].shape[1]
            cols = base + rv + rw
            L, C, A, B = lp.L[t], plan.C[t], plan.A[t], plan.B[t]
            Hx = np.zeros((n, cols))
            Hx[:, :n] = L @ C
            Hx[:, n:2 * n] = eye - L @ C
            Hx[:, base:base + rv] = L @ plan.Fv[t]
            Ua = lp.K[t] @ Hx
            rq, rr = FQ[t].shape[1], FR[t].shape[1]
            M = np.zeros((2 * n + rq + rr, cols))
            M[:n, :n] = A
            M[:n, 2 * n:base] = B
            M[:n, base + rv:cols] = plan.Fw[t]
            M[n:2 * n] = A @ Hx
            M[n:2 * n, 2 * n:base] += B
            M[2 * n:2 * n + rq, :n] = FQ[t].T
            M[2 * n + rq:, 2 * n:base] = FR[t].T
            self.Ua.append(Ua)
            self.M.append(M)
            self.Hx.append(Hx)
            self.cols.append(cols)
        # portions handed in at their draw step go straight into the ring, in runs of
        # consecutive slots; the others wait in ``pending`` until their step
        self.runs: list[list] = [[] for _ in range(T)]
        for tau in range(T):
            now = 0 if self.anticipative else tau
            for row, r, idx, F in plan.groups[tau]:
                runs, late = [], []
                for j, kk in enumerate(idx.tolist()):
                    slot = int(plan.port_t[kk]) % D
                    if int(sched[kk]) != now:
                        late.append((j, slot, int(sched[kk])))
                    elif runs and runs[-1][1] == j and runs[-1][2] + (j - runs[-1][0]) == slot:
                        runs[-1][1] = j + 1
                    else:
                        runs.append([j, j + 1, slot])
                self.runs[tau].append((row, r, idx.size, F, runs, late))

    def run(self, seed: int, first_block: int, nb: int, rec_hi: int):
        plan, T, n, m, D, base = self.plan, self.plan.T, self.plan.n, self.plan.m, self.D, self.base
        gm = [np.random.Generator(np.random.SFC64(np.random.SeedSequence(seed, spawn_key=(j, 0))))
              for j in range(first_block, first_block + nb)]
        gf = [np.random.Generator(np.random.SFC64(np.random.SeedSequence(seed, spawn_key=(j, 1))))
              for j in range(first_block, first_block + nb)]
        S = np.zeros((nb, max(self.cols), BLOCK))
        Ring = np.zeros((nb, D * n, BLOCK))
        buff = np.empty((nb, max(max(plan.qf), 1), BLOCK))
        tmp_u = np.empty((nb, m, BLOCK))
        pending: dict[int, list] = {}
        costs = np.empty((nb, T + 1, BLOCK))
        total = np.zeros((nb, BLOCK))
        rec = _new_record(rec_hi, T, n, m)

        def portions(tau: int) -> None:
            q = plan.qf[tau]
            if q == 0:
                return
            for j, g in enumerate(gf):
                g.standard_normal(out=buff[j, :q])
            for row, r, kg, F, runs, late in self.runs[tau]:
                P = F @ buff[:, row:row + r * kg].reshape(nb, kg, r, BLOCK)   # (nb, kg, n, b)
                for j0, j1, slot in runs:
                    Ring[:, slot * n:(slot + j1 - j0) * n] += P[:, j0:j1].reshape(nb, (j1 - j0) * n, BLOCK)
                for j, slot, s in late:
                    pending.setdefault(s, []).append((slot, P[:, j]))

        for t in range(T):
            cols = self.cols[t]
            q = plan.qm[t]
            if t == 0:
                rX = plan.FX.shape[1]
                tmp = np.empty((nb, max(q, 1), BLOCK))
                for j, g in enumerate(gm):
                    g.standard_normal(out=tmp[j, :q])
                if rX:
                    S[:, :n] = plan.FX @ tmp[:, :rX]
                S[:, base:cols] = tmp[:, rX:q]
                if self.anticipative:
                    for tau in range(T):
                        portions(tau)
            elif q:
                for j, g in enumerate(gm):
                    g.standard_normal(out=S[j, base:cols])
            if not self.anticipative:
                portions(t)
            for slot, val in pending.pop(t, ()):
                Ring[:, slot * n:(slot + 1) * n] += val
            St = S[:, :cols]
            np.matmul(self.Ua[t], St, out=tmp_u)
            if self.G[t] is not None:
                tmp_u -= self.G[t] @ Ring
            S[:, 2 * n:base] = tmp_u
            out = self.M[t] @ St
            if rec is not None:
                _record(rec, t, S[:, :n], tmp_u, self.Hx[t] @ St, rec_hi)
            c = np.einsum("ijk,ijk->ik", out[:, 2 * n:], out[:, 2 * n:])
            costs[:, t] = c
            total += c
            d = Ring[:, (t % D) * n:(t % D + 1) * n]
            np.add(out[:, :n], d, out=S[:, :n])
            if self.predict:
                np.add(out[:, n:2 * n], d, out=S[:, n:2 * n])
            else:
                S[:, n:2 * n] = out[:, n:2 * n]
            d[...] = 0.0
        z = self.FQT @ S[:, :n]
        c = np.einsum("ijk,ijk->ik", z, z)
        costs[:, T] = c
        total += c
        if rec is not None:
            rec["x"][:, T] = _flat(S[:, :n], 0, rec_hi)
        return costs, total, rec


def _new_record(rec_hi: int, T: int, n: int, m: int) -> dict | None:
    if not rec_hi:
        return None
    return {"x": np.empty((rec_hi, T + 1, n)), "u": np.empty((rec_hi, T, m)),
            "x_hat": np.empty((rec_hi, T, n)), "has_xhat": True}


def _record(rec: dict, t: int, x: np.ndarray, u: np.ndarray, xh: np.ndarray | None, rec_hi: int) -> None:
    rec["x"][:, t] = _flat(x, 0, rec_hi)
    rec["u"][:, t] = _flat(u, 0, rec_hi)
    if xh is None:
        rec["has_xhat"] = False
    else:
        rec["x_hat"][:, t] = _flat(xh, 0, rec_hi)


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
        try:
            arr = np.asarray(xh, dtype=float)
        except (TypeError, ValueError):
            return None  # not an estimate array: nothing to record
        if arr.shape != (self.batch, self.n):
            return None
        return arr.reshape(self.nb, BLOCK, self.n).transpose(0, 2, 1)


# ---------------------------------------------------------------------- one chunk
def _flat(a: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """Rows lo..hi-1 (chunk-local trajectory index) of an array (nb, dim, BLOCK)."""
    nb, dim, b = a.shape
    return a.transpose(0, 2, 1).reshape(nb * b, dim)[lo:hi]


def _run_generic(payload: dict, first_block: int, nb: int, rec_hi: int):
    plan: _Plan = payload["plan"]
    T = plan.T
    ctrl = _Generic(payload["policy"], payload["name"], plan.n, plan.m, plan.k)
    plant = _Plant(plan, payload["schedule"], payload["seed"], first_block, nb)
    ctrl.reset(nb)
    rec = _new_record(rec_hi, T, plan.n, plan.m)
    costs = np.empty((nb, T + 1, BLOCK))
    total = np.zeros((nb, BLOCK))
    for t in range(T):
        y, rev = plant.begin(t)
        u = ctrl.step(t, y, rev)
        if rec is not None:
            _record(rec, t, plant.x, u, ctrl.estimate(), rec_hi)
        c = plant.end(t, u)
        costs[:, t] = c
        total += c
    c = _quad(plan.Q[T], plant.x)
    costs[:, T] = c
    total += c
    if rec is not None:
        rec["x"][:, T] = _flat(plant.x, 0, rec_hi)
    return costs, total, rec


def _run_chunk(payload: dict, first_block: int, nb: int) -> dict:
    T = payload["plan"].T
    samples, record = payload["samples"], payload["record"]
    start = first_block * BLOCK
    rec_hi = max(0, min(record, start + nb * BLOCK) - start)
    if payload["kind"] == "fast":
        costs, total, rec = payload["fast"].run(payload["seed"], first_block, nb, rec_hi)
    else:
        costs, total, rec = _run_generic(payload, first_block, nb, rec_hi)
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
_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _default_start_method() -> str:
    """Python's default start method on this platform, without fixing it."""
    if sys.platform == "win32" or sys.platform == "darwin":
        return "spawn"
    return "forkserver" if sys.version_info >= (3, 14) else "fork"


def _worker_init(payload: Any, pickled: bool) -> None:
    global _WORKER_PAYLOAD
    _WORKER_PAYLOAD = pickle.loads(payload) if pickled else payload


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
    from ..model.problem import Problem
    from ..closed_form.solution import Solution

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


def _chunk_blocks(plan: _Plan, depth_truth: int, depth_view: int, nblocks: int, workers: int) -> int:
    """Default blocks per chunk: what fits :data:`CHUNK_BYTES`, at most :data:`MAX_CHUNK_BLOCKS`,
    and small enough to give every worker several chunks."""
    n, k, m = plan.n, plan.k, plan.m
    floats = ((plan.T + 2) + (depth_truth + depth_view) * n + 2 * max(plan.qf) + max(plan.qm)
              + 10 * (n + m + k))
    cb = max(1, min(MAX_CHUNK_BLOCKS, CHUNK_BYTES // (8 * floats * BLOCK)))
    if workers > 1:
        cb = min(cb, max(1, -(-nblocks // (4 * workers))))
    return cb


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
    start_method: str | None = None,
) -> MonteCarloResult:
    """Simulate N closed-loop trajectories of the true system under a policy.

    Parameters
    ----------
    source : Problem, Solution or (LQGSystem, Forecast)
        The problem.  A Solution avoids re-solving for built-in policies.
    policy : str, LinearPolicy or Policy, default "optimal"
        A built-in name (see :mod:`lqgf_opt.simulation.policies`), a LinearPolicy, or any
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
        Worker processes.  Does not change the result.  The result's
        ``workers`` is the number actually used (at most the number of chunks).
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
    start_method : str, optional
        multiprocessing start method of the workers; default Python's
        (``"fork"`` on Linux before Python 3.14: fast start, nothing pickled).
        With ``"spawn"`` or ``"forkserver"`` the policy must be picklable, a
        script must guard its entry point with ``if __name__ == "__main__":``,
        and the workers' BLAS threads default to 1 (OPENBLAS_NUM_THREADS etc.,
        unless set).  Forked workers inherit the parent's BLAS threading; for
        large systems set OPENBLAS_NUM_THREADS=1 before starting Python.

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
    >>> from lqgf_opt import LQGSystem, Forecast, Problem, solve
    >>> prob = Problem(LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=20),
    ...                Forecast.window(1, horizon=20, H=3, gamma=0.5, alpha=1.0))
    >>> res = simulate(prob, "truncated-1", samples=10000, seed=7, record=2)
    >>> res.samples, res.path, res.trajectories.u.shape
    (10000, 'fast', (2, 20, 1))
    >>> from lqgf_opt.simulation.evaluation import exact_cost
    >>> abs(res.z_score(exact_cost(prob, "truncated-1").total)) < 4
    True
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
        from ..closed_form.solver import solve

        parse_policy_name(policy)  # a bad name fails before the solve
        solution = solve(system, forecast)
    name, runnable, linear = resolve_policy(policy, solution, runnable=not fast)
    if linear is not None:
        check_linear_policy(linear, system, forecast)
    plan = _Plan.build(system, forecast)
    if fast and linear is not None:
        schedule = np.array(linear.schedule)
        payload = {"kind": "fast", "fast": _FastLinear(linear, plan)}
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
        cb = _chunk_blocks(plan, dt, dv, nblocks, workers)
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
    workers = min(workers, len(tasks))
    try:
        if workers == 1:
            for b0, nb in tasks:
                results.append(_run_chunk(payload, b0, nb))
                if bar is not None:
                    bar.update(min(samples, (b0 + nb) * BLOCK) - b0 * BLOCK)
        else:
            results = _run_parallel(payload, tasks, workers, samples, bar, name, start_method)
    finally:
        if bar is not None:
            bar.close()
    elapsed = time.perf_counter() - t0
    return _combine(results, name, samples, seed, anticipative, path, cb * BLOCK,
                    workers, elapsed, system.T, record)


def _run_parallel(payload: dict, tasks: list, workers: int, samples: int, bar: Any, name: str,
                  start_method: str | None) -> list[dict]:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    # resolve the name ourselves: get_context(None) would fix the process-wide default
    method = start_method or multiprocessing.get_start_method(allow_none=True) or _default_start_method()
    try:
        ctx = multiprocessing.get_context(method)
    except ValueError:
        raise ValidationError(
            f"start_method: must be one of {multiprocessing.get_all_start_methods()}, found {start_method!r}"
        ) from None
    forked = ctx.get_start_method() == "fork"
    if forked:
        init = (payload, False)      # inherited by the children, never pickled
    else:
        try:
            init = (pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL), True)
        except Exception as exc:  # noqa: BLE001 - any pickling failure means "not picklable"
            raise ValidationError(
                f"policy {name!r}: cannot be sent to worker processes ({type(exc).__name__}: {exc}); "
                "use workers=1 or start_method='fork'"
            ) from None
    results = []
    # The workers already use the cores; BLAS threads inside them would oversubscribe.
    # Spawned processes read these when their BLAS loads (an explicit user setting wins).
    saved = {v: os.environ.get(v) for v in _THREAD_VARS}
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                             initializer=_worker_init, initargs=init) as ex:
        try:
            for v in _THREAD_VARS:
                os.environ.setdefault(v, "1")
            futs = [ex.submit(_worker_chunk, b0, nb) for b0, nb in tasks]
        finally:
            for v, val in saved.items():
                if val is None:
                    os.environ.pop(v, None)
                else:
                    os.environ[v] = val
        try:
            for fut in as_completed(futs):
                res = fut.result()
                results.append(res)
                if bar is not None:
                    b0, nb = res["first"], res["cnt"].size
                    bar.update(min(samples, (b0 + nb) * BLOCK) - b0 * BLOCK)
        except BrokenProcessPool as exc:
            hint = "" if forked else (
                "; a script that runs simulate(workers > 1) with the spawn or forkserver start method "
                "must guard its entry point with `if __name__ == '__main__':`")
            raise LqgfError(f"simulate: a worker process died ({exc}){hint}") from None
        finally:
            for f in futs:
                f.cancel()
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
