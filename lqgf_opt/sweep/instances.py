"""Seeded random problem instances for the verification campaign.

Instance ``i`` of campaign seed ``S`` is a problem-file dictionary drawn from
``numpy.random.default_rng([S, i])`` alone, so it does not depend on how many
instances are drawn, in which order, or where.  The draws cover, in
proportions fixed below:

- time-invariant and time-varying systems (per-step A, B, C, Q, R, V and W);
- singular V (exact measurements, ``V = 0``) and partially noiseless outputs
  (a rank-deficient V);
- singular Q (rank n - 1 at every step; Q_T has full rank, so J* > 0), singular X;
- tilde-W = 0 (everything forecastable: ``preview``, ``window`` with
  gamma = 1, ``explicit`` with a zero unforecast part);
- rank-deficient forecast portions;
- each forecast model, in turn: ``window`` (both conventions), ``preview``,
  ``none``, ``explicit``.

The dictionary is what a problem file holds, so a saved instance reproduces
the run exactly (JSON writes floats with enough digits to read them back
bit for bit).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["MODELS", "GENERATOR_VERSION", "make_instance", "features"]

#: Forecast models, cycled by instance index.
MODELS = ("window", "preview", "none", "explicit")

#: Bumped whenever the draws change (part of a campaign's identity, so a resumed
#: campaign never mixes instances of two generator versions).
GENERATOR_VERSION = 1


def _psd(rng: np.random.Generator, n: int, rank: int, scale: float = 1.0) -> np.ndarray:
    G = rng.standard_normal((n, rank)) * np.sqrt(scale / max(rank, 1))
    M = G @ G.T
    return 0.5 * (M + M.T)


def _rank(rng: np.random.Generator, n: int, deficient: bool) -> int:
    return int(rng.integers(0, n)) if deficient else n


def _list(a: Any) -> Any:
    return np.asarray(a, dtype=float).tolist()


def make_instance(seed: int, index: int, max_T: int = 12) -> dict[str, Any]:
    """The problem-file dictionary of instance ``index`` of campaign ``seed``.

    Parameters
    ----------
    seed, index : int
        Non-negative.
    max_T : int
        Largest horizon (>= 2); horizons are drawn from 2..max_T.

    Returns
    -------
    dict
        ``name``, ``description``, ``horizon``, ``system``, ``forecast``.

    Examples
    --------
    >>> from lqgf_opt import parse_problem
    >>> d = make_instance(0, 3)
    >>> d["forecast"]["model"], parse_problem(d).system.T <= 12
    ('explicit', True)
    """
    rng = np.random.default_rng([int(seed), int(index)])
    model = MODELS[index % len(MODELS)]
    tv = bool(rng.random() < 0.5)
    n = int(rng.integers(1, 4))
    m = int(rng.integers(1, 3))
    T = int(rng.integers(2, max_T + 1))
    v_kind = str(rng.choice(["regular", "singular", "partial"], p=[0.5, 0.2, 0.3]))
    # exact measurements need no more outputs than states; a partly noiseless V needs two outputs
    k = int(rng.integers(1, n + 1)) if v_kind == "singular" else int(rng.integers(1, 4))
    if v_kind == "partial" and k == 1:
        k = 2
    q_sing = bool(rng.random() < 0.3)
    x_sing = bool(rng.random() < 0.25)
    rank_def = bool(rng.random() < 0.4)
    steps = T if tv else 1

    def seq(make, count=steps):
        mats = [make() for _ in range(count)]
        return _list(mats) if tv else _list(mats[0])

    def stable():
        M = rng.standard_normal((n, n))
        rad = max(abs(np.linalg.eigvals(M)).max(), 1e-12)
        return M * (rng.uniform(0.5, 1.2) / rad)

    r_scale = float(10.0 ** rng.uniform(-1, 1))

    def make_v():
        if v_kind == "singular":
            return np.zeros((k, k))
        if v_kind == "partial":
            return _psd(rng, k, int(rng.integers(1, k)), 0.5)
        return _psd(rng, k, k, 0.5) + 0.05 * np.eye(k)

    system = {
        "A": seq(stable),
        "B": seq(lambda: rng.standard_normal((n, m))),
        "C": seq(lambda: rng.standard_normal((k, n)), steps + (1 if tv else 0)),
        "Q": seq(lambda: _psd(rng, n, n - 1 if q_sing else n)),
        "R": seq(lambda: r_scale * (_psd(rng, m, m) + 0.2 * np.eye(m))),
        "X": _list(_psd(rng, n, _rank(rng, n, True) if x_sing else n)),
        "V": seq(make_v, steps + (1 if tv else 0)),
        # a full-rank terminal weight keeps J* > 0 (with Q = 0 and Q_T = 0 there is nothing to compare)
        "QT": _list(_psd(rng, n, n)),
    }

    def total_w():
        return seq(lambda: _psd(rng, n, _rank(rng, n, rank_def) or 1, 0.5))

    if model == "window":
        g = rng.random()
        gamma = 0.0 if g < 0.1 else 1.0 if g < 0.35 else float(rng.uniform(0.05, 0.95))
        forecast = {"model": "window", "W": total_w(), "H": int(rng.integers(1, 5)), "gamma": gamma,
                    "alpha": float(2.0 ** rng.uniform(-2, 2)),
                    "convention": str(rng.choice(["lookahead", "ratio"]))}
    elif model == "preview":
        forecast = {"model": "preview", "W": total_w(), "H": int(rng.integers(1, 5))}
    elif model == "none":
        forecast = {"model": "none", "W": total_w()}
    else:
        tw_zero = bool(rng.random() < 0.3)
        unforecast = [np.zeros((n, n)) if tw_zero else _psd(rng, n, n, 0.5) for _ in range(T)]
        portions = []
        for t in range(T):
            top = min(3, t)
            lags = sorted(rng.choice(top + 1, size=int(rng.integers(1, top + 2)), replace=False).tolist())
            for lag in lags:
                r = (int(rng.integers(1, n + 1)) if n > 1 else 1) if rank_def else n
                portions.append({"t": t, "tau": t - lag, "cov": _list(_psd(rng, n, r, 0.5))})
        forecast = {"model": "explicit", "unforecast": _list(unforecast), "portions": portions}
    return {
        "name": f"campaign-{seed}-{index}",
        "description": f"random instance {index} of `lqgf campaign --seed {seed}` "
                       f"(generator version {GENERATOR_VERSION}, max T {max_T})",
        "horizon": T, "system": system, "forecast": forecast,
    }


def features(problem: Any, data: dict[str, Any]) -> dict[str, Any]:
    """What an instance exercises, read from the parsed problem (and its file dictionary).

    Returns
    -------
    dict
        ``model``, ``time_varying``, ``n``, ``m``, ``k``, ``T``, ``V`` (``"regular"``,
        ``"singular"`` = all zero, ``"partial"`` = rank-deficient), ``Q_singular``,
        ``X_singular``, ``tW_zero``, ``rank_deficient`` (some portion of rank < n).
    """
    s, f = problem.system, problem.forecast
    n = s.n

    def rank(M):
        return int(np.linalg.matrix_rank(M, tol=1e-9 * max(1.0, float(np.abs(M).max(initial=0.0)))))

    v_ranks = [rank(V) for V in s.V]
    if all(r == 0 for r in v_ranks):
        v_kind = "singular"
    elif any(r < s.k for r in v_ranks):
        v_kind = "partial"
    else:
        v_kind = "regular"
    return {
        "model": f.model,
        "time_varying": not s.is_time_invariant,
        "n": n, "m": s.m, "k": s.k, "T": s.T,
        "V": v_kind,
        "Q_singular": any(rank(Q) < n for Q in s.Q),
        "X_singular": rank(s.X) < n,
        "tW_zero": bool(np.all(f.unforecast == 0.0)),
        "rank_deficient": any(rank(c) < n for c in f.cov),
    }
