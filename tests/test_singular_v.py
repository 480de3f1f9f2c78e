"""The filter's singular-innovation branch with V != 0 (issue 14): partially noiseless outputs.

C = I and V = diag(1, 0): one output is exact, and with no variance along the
second state that state is known exactly.  The innovation covariance is then
singular although V is not zero, so the pseudo-inverse update (with its
``+ L V L'`` Joseph term) is what runs.  Dense Gaussian conditioning
(tests/dense_reference.py) is the reference; ``lqgf verify`` must pass the
right filter and FAIL the one that drops ``L V L'``.
"""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

import lqgf_opt.closed_form.kalman as kalman
from conftest import EXAMPLES, random_problem
from dense_reference import conditional_error_covariances
from lqgf_opt import load_problem, solve
from lqgf_opt.verify import verify

EXAMPLE = EXAMPLES / "partially_noiseless.json"
D = np.array([1.0, -2.0, 0.5])


def _random(seed, **kw):
    return random_problem(seed, n=3, m=1, k=2, T=7, time_varying=True, V_rank=1, zero_direction=D, **kw)


PROBLEMS = {
    "example": lambda: load_problem(EXAMPLE),
    "random-tv": lambda: _random(71),
    "random-tv-rank-deficient-portions": lambda: _random(72, portion_rank=1, max_lag=2),
}


@pytest.fixture
def count_singular(monkeypatch):
    calls = []
    orig = kalman._update_singular

    def counting(*a, **kw):
        calls.append(1)
        return orig(*a, **kw)

    monkeypatch.setattr(kalman, "_update_singular", counting)
    return calls


def _drop_lvl(monkeypatch):
    """The issue-14 mutant: the singular branch without + L V L'."""
    def update(Sp, C, V, tol):
        L, St = kalman.__dict__["_orig_update_singular"](Sp, C, V, tol)
        return L, St - L @ V @ L.T

    monkeypatch.setattr(kalman, "_orig_update_singular", kalman._update_singular, raising=False)
    monkeypatch.setattr(kalman, "_update_singular", update)


@pytest.mark.parametrize("name", sorted(PROBLEMS))
def test_filter_matches_dense_conditioning(name, count_singular):
    prob = PROBLEMS[name]()
    V = np.asarray(prob.system.V)
    assert np.all(np.linalg.matrix_rank(V) < prob.system.k) and np.all(np.abs(V).max(axis=(1, 2)) > 0)
    sol = solve(prob)
    assert count_singular, "the singular-innovation branch was not reached"
    ref = conditional_error_covariances(prob.system, prob.forecast)
    scale = float(np.abs(ref).max())
    # two exact computations of the same conditional covariance: round-off apart
    assert_allclose(sol.Sigma, ref, rtol=0, atol=1e-10 * scale)


@pytest.mark.parametrize("name", sorted(PROBLEMS))
def test_verify_passes_partially_noiseless(name):
    rep = verify(PROBLEMS[name](), "all")
    assert rep.passed, "\n" + rep.table()


@pytest.mark.parametrize("name", sorted(PROBLEMS))
def test_dropping_lvl_is_caught(name, monkeypatch):
    prob = PROBLEMS[name]()
    ref = conditional_error_covariances(prob.system, prob.forecast)
    _drop_lvl(monkeypatch)
    sol = solve(prob)
    err = float(np.abs(sol.Sigma - ref).max() / np.abs(ref).max())
    assert err > 1e-3          # the dense reference tells the mutant apart ...
    rep = verify(prob, ("cvxpy", "casadi"))
    assert rep.verdict == "closed form" and rep.exit_status == 1, "\n" + rep.table()   # ... and so does verify
    assert not rep.check("law: casadi/piqp u-responses, all steps").passed


def test_zero_direction_has_zero_variance():
    prob = _random(73)
    d = D / np.linalg.norm(D)
    sol = solve(prob)
    # the state along d is known exactly at every step
    assert_allclose(np.einsum("i,tij,j->t", d, sol.Sigma, d), 0.0, rtol=0, atol=1e-12)


def _rotated_example(seed):
    """The example in random orthonormal coordinates: its exact zeros become round-off."""
    from lqgf_opt import Forecast, LQGSystem, Problem

    base = load_problem(EXAMPLE)
    s = base.system
    Qo, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((2, 2)))
    sysm = LQGSystem.create(Qo @ s.A[0] @ Qo.T, Qo @ s.B[0], s.C[0] @ Qo.T, Qo @ s.Q[0] @ Qo.T, s.R[0],
                            Qo @ s.X @ Qo.T, s.V[0], horizon=s.T, QT=Qo @ s.QT @ Qo.T)
    fc = Forecast.window(Qo @ np.diag([0.2, 0.0]) @ Qo.T, horizon=s.T, H=3, gamma=0.6, alpha=0.8)
    return Problem(sysm, fc, f"rotated-{seed}")


def test_rotated_example_matches_dense_conditioning():
    # In rotated coordinates the zero eigenvalue of the innovation covariance is
    # round-off of either sign; keeping a positive one (a pseudo-inverse threshold
    # at round-off) divides by it and moves Sigma by up to 3e-8 on these seeds.
    worst = 0.0
    for seed in range(12):
        prob = _rotated_example(seed)
        ref = conditional_error_covariances(prob.system, prob.forecast)
        err = float(np.abs(solve(prob).Sigma - ref).max() / np.abs(ref).max())
        worst = max(worst, err)
    # two exact computations of one conditional covariance: observed 6e-15
    assert worst < 1e-12, worst
