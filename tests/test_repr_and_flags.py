"""Short reprs and the ``is_time_invariant`` property (issue 8, item 8)."""

from __future__ import annotations

import numpy as np
import pytest

from lqgf_opt import DimensionError, LQGSystem, load_problem, solve

from conftest import EXAMPLES


def test_reprs_are_one_short_line():
    prob = load_problem(EXAMPLES / "robot.json")
    sol = solve(prob)
    for obj in (prob.system, prob.forecast, prob, sol):
        text = repr(obj)
        assert "\n" not in text and len(text) < 250, text
    assert repr(prob.system) == "LQGSystem(T=50, n=4, m=2, k=4, time-invariant)"
    assert repr(prob.forecast).startswith("Forecast(model='window', T=50, n=4, K=240 portions, H=5")
    assert repr(sol).startswith("Solution(J*=1836.625")


def test_is_time_invariant_is_a_property():
    lti = LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=5)
    assert lti.is_time_invariant is True
    # a change in any single per-step matrix makes it time-varying
    for field in ("A", "B", "C", "Q", "R", "V"):
        length = 6 if field in ("C", "V") else 5
        steps = [1.0] * length
        steps[2] = 2.0
        kw = dict(A=1, B=1, C=1, Q=1, R=1, X=1, V=1)
        kw[field] = [[[v]] for v in steps]
        sys_ = LQGSystem.create(**kw, horizon=5)
        assert sys_.is_time_invariant is False, field
        assert "time-varying" in repr(sys_)
    # the terminal weight alone does not make a system time-varying
    assert LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=5, QT=7).is_time_invariant is True
    assert load_problem(EXAMPLES / "time_varying.json").system.is_time_invariant is False


def test_with_horizon_uses_the_property():
    lti = LQGSystem.create(np.eye(2), [[0.0], [1.0]], np.eye(2), np.eye(2), 1, np.eye(2), np.eye(2), horizon=4)
    assert lti.with_horizon(9).T == 9
    tv = load_problem(EXAMPLES / "time_varying.json").system
    with pytest.raises(DimensionError, match="only a time-invariant system"):
        tv.with_horizon(9)
