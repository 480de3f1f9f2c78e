"""Exact outputs of every state (C invertible, V = 0) with a perfect preview make
the filter error exactly zero at every step.  With an unstable A the computed
Sigma_t is round-off that A amplifies unless the filter keeps it PSD and keeps
using the exact outputs however small the innovation covariance gets."""

from __future__ import annotations

import numpy as np
import pytest

from lqgf_opt import Forecast, LQGSystem, solve


@pytest.mark.parametrize("T", [40, 400])
def test_exact_full_outputs_keep_the_filter_error_at_zero(T):
    rng = np.random.default_rng(0)
    A = np.diag([2.5, 2.0, 0.8, 0.6]) + 0.1 * rng.standard_normal((4, 4))
    C = rng.standard_normal((4, 4))
    system = LQGSystem.create(A, np.eye(4)[:, :1], C, np.eye(4), 1.0, np.eye(4), np.zeros((4, 4)),
                              horizon=T)
    sol = solve(system, Forecast.preview(np.eye(4), horizon=T, H=2))
    traces = np.trace(sol.Sigma, axis1=1, axis2=2)
    # Sigma_t = 0 exactly; what is left is the round-off of one update of X = I
    # (a few ulps of trace(X) = 4), which must not grow with t.
    assert np.max(np.abs(traces)) <= 1e-13
    # J_est = sum_t tr(. Sigma_t) is zero up to that round-off times the weights
    assert abs(sol.cost.est) <= 1e-9 * sol.cost.total
