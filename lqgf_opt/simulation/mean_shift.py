"""Run a zero-mean law about a known mean trajectory (certainty equivalence).

With known means every linear policy of the closed form (classical,
filter-only, truncated-h, earliest) shares the optimal law's mean part: the
mean trajectory ``xbar_t, ubar_t`` of :func:`lqgf_opt.closed_form.means.mean_part`.
:class:`MeanShifted` hands the inner policy ``y_t - C_t xbar_t`` (the output
deviation) and returns ``ubar_t + inner(...)``.  For a filter-based law
``u = K x-hat + k_t - sum G d`` this is exactly the law with its filter
started at ``x0_mean`` and predicting with ``w_mean`` (``docs/theory.md``).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

__all__ = ["MeanShifted"]


class MeanShifted:
    """``u_t = ubar_t + inner.step(y_t - C_t xbar_t, revealed)``.

    Parameters
    ----------
    inner : Policy
        A zero-mean law (reset/step; optional reveal_schedule).
    system : LQGSystem
    x_mean : ndarray, shape (T+1, n)
    u_mean : ndarray, shape (T, m)
    """

    def __init__(self, inner: Any, system, x_mean: np.ndarray, u_mean: np.ndarray) -> None:
        self.inner = inner
        self.name = getattr(inner, "name", "policy")
        self._C = system.C
        self._ymean = np.einsum("tkn,tn->tk", system.C[: system.T], x_mean[: system.T])
        self._u = np.asarray(u_mean, dtype=float)
        self._t = 0
        if hasattr(inner, "reveal_schedule"):
            self.reveal_schedule = inner.reveal_schedule

    def reset(self, batch: int | None = None) -> None:
        self.inner.reset(batch)
        self._t = 0

    def step(self, y: Any, revealed: Mapping[int, Any] | None = None) -> np.ndarray:
        t = self._t
        u = np.asarray(self.inner.step(np.asarray(y, dtype=float) - self._ymean[t], revealed), dtype=float)
        self._t = t + 1
        return u + self._u[t]
