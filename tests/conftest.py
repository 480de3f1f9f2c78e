"""Shared fixtures and seeded generators of random test problems."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lqgf_opt import Forecast, LQGSystem, Problem, load_problem

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


def random_psd(rng: np.random.Generator, n: int, rank: int | None = None, scale: float = 1.0) -> np.ndarray:
    """A random symmetric PSD matrix of the given rank (full by default)."""
    r = n if rank is None else rank
    G = rng.standard_normal((n, r)) * np.sqrt(scale / max(r, 1))
    return G @ G.T


def random_system(
    rng: np.random.Generator,
    n: int = 3,
    m: int = 2,
    k: int = 2,
    T: int = 6,
    *,
    time_varying: bool = False,
    V_zero: bool = False,
    Q_rank: int | None = None,
    V_rank: int | None = None,
    zero_direction: np.ndarray | None = None,
) -> LQGSystem:
    """A random system; time-varying ones get fresh matrices at every step.

    ``V_rank``: rank-deficient, nonzero V_t (partially noiseless outputs).
    ``zero_direction``: a unit vector d with zero variance forever: X d = 0,
    d' A_t = lambda_t d', and the first output measures d' x without noise
    (use with ``random_forecast(..., null_direction=d)``).  Together they
    reach the filter's singular-innovation branch with V_t != 0.
    """
    steps = T if time_varying else 1

    def seq(make, count):
        mats = [make() for _ in range(count)]
        return mats if time_varying else mats[0]

    A = seq(lambda: rng.standard_normal((n, n)) * 0.6, steps)
    B = seq(lambda: rng.standard_normal((n, m)), steps)
    C = seq(lambda: rng.standard_normal((k, n)), steps + (1 if time_varying else 0))
    Q = seq(lambda: random_psd(rng, n, Q_rank), steps)
    R = seq(lambda: random_psd(rng, m) + 0.3 * np.eye(m), steps)
    V = (np.zeros((k, k)) if V_zero else
         seq(lambda: random_psd(rng, k) + 0.05 * np.eye(k), steps + (1 if time_varying else 0)))
    X = random_psd(rng, n)
    if V_rank is not None:
        V = seq(lambda: random_psd(rng, k, V_rank), steps + (1 if time_varying else 0))
    if zero_direction is not None:
        d = np.asarray(zero_direction, float) / np.linalg.norm(zero_direction)
        Pd = np.eye(n) - np.outer(d, d)

        def keep_d(M):   # d' M = lam d': the variance along d stays zero
            return M + np.outer(d, rng.uniform(0.5, 1.0) * d - d @ M)

        A = [keep_d(a) for a in A] if time_varying else keep_d(A)

        def first_row_d(Cm):
            Cm = np.array(Cm)
            Cm[0] = d
            return Cm

        def noiseless_first(Vm):
            Vm = np.array(Vm)
            Vm[0, :] = 0.0
            Vm[:, 0] = 0.0
            return Vm

        C = [first_row_d(c) for c in C] if time_varying else first_row_d(C)
        V = [noiseless_first(v) for v in V] if isinstance(V, list) else noiseless_first(V)
        X = Pd @ X @ Pd
    return LQGSystem.create(A, B, C, Q, R, X, V, horizon=T, QT=random_psd(rng, n))


def random_forecast(
    rng: np.random.Generator,
    T: int,
    n: int,
    *,
    max_lag: int = 3,
    unforecast_rank: int | None = None,
    portion_rank: int | None = None,
    density: float = 0.7,
    null_direction: np.ndarray | None = None,
) -> Forecast:
    """Random explicit portions (t, tau) with t - tau <= max_lag.

    ``null_direction``: every covariance has this vector in its null space.
    """
    portions = []
    for t in range(T):
        for tau in range(max(0, t - max_lag), t + 1):
            if rng.random() < density:
                portions.append((t, tau, random_psd(rng, n, portion_rank, 0.5)))
    Wt = [random_psd(rng, n, unforecast_rank, 0.5) if unforecast_rank != 0 else np.zeros((n, n))
          for _ in range(T)]
    if null_direction is not None:
        d = np.asarray(null_direction, float) / np.linalg.norm(null_direction)
        Pd = np.eye(n) - np.outer(d, d)
        portions = [(t, tau, Pd @ c @ Pd) for t, tau, c in portions]
        Wt = [Pd @ w @ Pd for w in Wt]
    return Forecast.explicit(Wt, portions, horizon=T)


def random_problem(seed: int, **kw) -> Problem:
    rng = np.random.default_rng(seed)
    fkw = {k: kw.pop(k) for k in ("max_lag", "unforecast_rank", "portion_rank", "density") if k in kw}
    if kw.get("zero_direction") is not None:
        fkw["null_direction"] = kw["zero_direction"]
    system = random_system(rng, **kw)
    return Problem(system, random_forecast(rng, system.T, system.n, **fkw))


@pytest.fixture(scope="session")
def robot() -> Problem:
    return load_problem(EXAMPLES / "robot.json")


@pytest.fixture(scope="session")
def scalar_r1() -> Problem:
    return load_problem(EXAMPLES / "scalar_R1.json")


@pytest.fixture(scope="session")
def scalar_r100() -> Problem:
    return load_problem(EXAMPLES / "scalar_R100.json")


def random_case(seed, *, n=3, m=2, k=2, T=8, time_varying=True, V_zero=False, tW_zero=False,
               rank_def=False, singular_Q=False, max_lag=3):
    """A seeded random problem with an explicit forecast (portions at random lags)."""
    rng = np.random.default_rng(seed)
    if V_zero:
        k = n

    def psd(rank, size):
        G = rng.normal(size=(size, rank))
        return G @ G.T

    def seq(make):
        return [make() for _ in range(T)] if time_varying else make()

    def stable():
        M = rng.normal(size=(n, n))
        return M * (rng.uniform(0.7, 1.1) / max(abs(np.linalg.eigvals(M))))

    A = seq(stable)
    B = seq(lambda: rng.normal(size=(n, m)))
    Q = seq(lambda: psd(n - 1 if singular_Q else n, n))
    R = seq(lambda: psd(m, m) + 0.3 * np.eye(m))
    X = psd(n, n)
    if V_zero:
        C, V = np.eye(n), np.zeros((n, n))
    elif time_varying:
        C = [rng.normal(size=(k, n)) for _ in range(T + 1)]
        V = [psd(k, k) + 0.1 * np.eye(k) for _ in range(T + 1)]
    else:
        C, V = rng.normal(size=(k, n)), psd(k, k) + 0.1 * np.eye(k)
    system = LQGSystem.create(A, B, C, Q, R, X, V, horizon=T, QT=psd(n, n))
    unforecast = [np.zeros((n, n)) if tW_zero else psd(n, n) * 0.5 for _ in range(T)]
    portions = []
    for t in range(T):
        top = min(max_lag, t)
        lags = sorted(rng.choice(np.arange(top + 1), size=rng.integers(1, top + 2), replace=False).tolist())
        for lag in lags:
            r = int(rng.integers(1, n + 1)) if rank_def else n
            portions.append((t, t - lag, psd(r, n) * 0.5))
    return Problem(system, Forecast.explicit(unforecast, portions, horizon=T), name=f"random-{seed}")
