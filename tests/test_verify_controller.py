"""``lqgf verify`` checks what users run: the OnlineController and simulate's policy (issue 8, item 7).

Each of three small controller bugs once passed ``lqgf verify`` on the robot
and the time-varying example.  Here each is put in as a monkeypatched mutant
of the real controller, and verify must FAIL it, blaming the closed form.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import EXAMPLES, random_problem
from lqgf_opt import load_problem
from lqgf_opt.closed_form.controller import LinearLoop, OnlineController
from lqgf_opt.verify import verify


def _mutant_step(bug: str):
    """OnlineController.step with one bug (the body otherwise mirrors the real one)."""
    orig_advance = LinearLoop._advance

    def step(self, y, revealed=None):
        t = self._t
        sol = self.solution
        if bug == "previous-gains" and t > 0:
            real = sol.feedforward
            sol_ff = lambda s: real(s - 1) if s == t else real(s)  # noqa: E731
        else:
            sol_ff = sol.feedforward

        def advance(self_, t_, y_, C, L, K, idx, gains, A, B, predict):
            if bug == "sign-flip":
                gains = -np.asarray(gains)
            if bug == "previous-gains":
                idx, gains = sol_ff(t_)
            if bug == "no-forecast-in-prediction":
                predict = False
            return orig_advance(self_, t_, y_, C, L, K, idx, gains, A, B, predict)

        self._advance = advance.__get__(self)
        try:
            return OnlineController.__dict__["_real_step"](self, y, revealed)
        finally:
            del self._advance

    return step


@pytest.fixture
def mutate(monkeypatch):
    monkeypatch.setattr(OnlineController, "_real_step", OnlineController.step, raising=False)

    def apply(bug):
        monkeypatch.setattr(OnlineController, "step", _mutant_step(bug))

    return apply


PROBLEMS = {
    "time_varying": lambda: load_problem(EXAMPLES / "time_varying.json"),
    "random": lambda: random_problem(61, n=3, m=2, k=2, T=6, time_varying=True, max_lag=3),
}


@pytest.mark.parametrize("problem", sorted(PROBLEMS))
@pytest.mark.parametrize("bug", ["sign-flip", "previous-gains", "no-forecast-in-prediction"])
def test_controller_bug_fails_verify(bug, problem, mutate):
    prob = PROBLEMS[problem]()
    assert verify(prob, "cvxpy").passed          # the real controller passes ...
    mutate(bug)
    rep = verify(prob, ("cvxpy", "casadi"))      # ... the mutant does not
    assert rep.verdict == "closed form" and rep.exit_status == 1, "\n" + rep.table()
    assert not rep.check("controller: OnlineController vs closed loop").passed
    for label in ("cvxpy/clarabel", "casadi/piqp"):
        assert not rep.check(f"law: {label} u-responses, all steps").passed
    # the programs agree among themselves: the closed form's controller is the outlier
    assert all(c.passed for c in rep.checks if c.name.startswith("routes: "))


def test_robot_sign_flip_fails_verify(robot, mutate):
    mutate("sign-flip")
    rep = verify(robot, "cvxpy")
    assert not rep.check("controller: OnlineController vs closed loop").passed
    assert not rep.check("law: cvxpy/clarabel u-responses, all steps").passed


def test_shared_loop_bug_fails_the_simulate_policy_check(monkeypatch):
    # a bug in the step shared by the OnlineController and simulate's LinearController
    prob = random_problem(62, n=2, m=1, k=1, T=5, time_varying=True, max_lag=2)
    orig = LinearLoop._advance

    def advance(self, t, y, C, L, K, idx, gains, A, B, predict):
        return orig(self, t, y, C, L, K, idx, gains, A, B, False)

    monkeypatch.setattr(LinearLoop, "_advance", advance)
    rep = verify(prob, "cvxpy")
    assert not rep.check("law: cvxpy/clarabel u-responses, all steps").passed
    assert rep.verdict in ("closed form", "inconclusive") and rep.exit_status == 1
