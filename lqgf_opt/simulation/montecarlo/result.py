"""The result of a Monte Carlo run, and the exact combination of per-block statistics."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .noise import BLOCK

__all__ = ["MonteCarloResult", "Trajectories", "combine"]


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
        >>> from lqgf_opt.simulation import simulate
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


def _t_quantile(df: int) -> float:
    """The 0.975 quantile of Student's t with ``df`` degrees of freedom."""
    from scipy.special import stdtrit

    return float(stdtrit(df, 0.975))


def combine(results, name, samples, seed, anticipative, path, chunk, workers, elapsed, T, record):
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
