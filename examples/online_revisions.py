"""Online control with a forecaster that publishes revised predictions.

A real forecast service publishes, at every step, its current prediction of
the coming disturbances, and revises it as new information arrives.  The
optimal controller takes the *increments* of those predictions (the forecast
portions of the model); :class:`lqgf_opt.RevisionTracker` computes them.

The forecaster below stands in for a real one.  It draws the portions that
the window model declares, so its predictions are exactly the model's
conditional means E[w_i | info at tau]; the average cost of many runs then
matches the closed form's J*.  A real service would publish its own numbers
in ``publish``.

Run from the repository root::

    python examples/online_revisions.py
"""

from __future__ import annotations

import numpy as np

from lqgf_opt import Forecast, LQGSystem, RevisionTracker, solve

# A mass-spring-damper, zero-order hold at dt = 0.1 (state: position, velocity).
A = [[0.995037, 0.098842], [-0.098842, 0.975269]]
B = [[0.004963], [0.098842]]
C = [[1.0, 0.0]]
Q, R = np.diag([1.0, 0.1]), 0.1
X, V = 0.1 * np.eye(2), 0.01
W = np.diag([0.001, 0.01])
T, H = 50, 5

system = LQGSystem.create(A, B, C, Q, R, X, V, horizon=T)
forecast = Forecast.window(W, horizon=T, H=H, gamma=0.7, alpha=0.8)
sol = solve(system, forecast)


class Forecaster:
    """At each step tau, publishes its prediction of w_tau, ..., w_{tau+H-1} for ``batch`` runs."""

    def __init__(self, forecast: Forecast, rng: np.random.Generator, batch: int) -> None:
        n = forecast.n
        self.horizon = forecast.T
        self.portion = {
            (i, tau): rng.multivariate_normal(np.zeros(n), cov, size=batch)
            for i, tau, cov in zip(forecast.t.tolist(), forecast.tau.tolist(), forecast.cov)
        }
        # the part of w_t that nobody can forecast
        self.rest = np.stack([rng.multivariate_normal(np.zeros(n), forecast.unforecast[t], size=batch)
                              for t in range(forecast.T)])
        self.zero = np.zeros((batch, n))

    def publish(self, tau: int) -> dict[int, np.ndarray]:
        """The revised predictions published at tau: what is known of each w_i so far."""
        return {
            i: sum((p for (j, s), p in self.portion.items() if j == i and s <= tau), self.zero)
            for i in range(tau, min(tau + H, self.horizon))
        }

    def disturbance(self, t: int) -> np.ndarray:
        """The w_t that actually happens."""
        return sum((p for (j, _), p in self.portion.items() if j == t), self.rest[t])


def run(batch: int, seed: int) -> np.ndarray:
    """Closed-loop cost of ``batch`` independent runs of the online loop."""
    rng = np.random.default_rng(seed)
    forecaster = Forecaster(forecast, rng, batch)
    ctrl = sol.controller()
    ctrl.reset(batch)
    tracker = RevisionTracker(forecast)
    tracker.reset(batch)
    s = system
    x = rng.multivariate_normal(np.zeros(s.n), s.X, size=batch)
    cost = np.zeros(batch)
    for t in range(T):
        y = x @ s.C[t].T + rng.multivariate_normal(np.zeros(s.k), s.V[t], size=batch)
        revealed = tracker.portions(t, forecaster.publish(t))   # increments of the revised predictions
        u = ctrl.step(y, revealed)
        cost += np.einsum("bi,ij,bj->b", x, s.Q[t], x) + np.einsum("bi,ij,bj->b", u, s.R[t], u)
        x = x @ s.A[t].T + u @ s.B[t].T + forecaster.disturbance(t)
    return cost + np.einsum("bi,ij,bj->b", x, s.QT, x)


if __name__ == "__main__":
    costs = run(batch=4000, seed=1)
    mean = costs.mean()
    se = costs.std(ddof=1) / np.sqrt(costs.size)
    z = (mean - sol.cost.total) / se
    print(f"online loop, {costs.size} runs: mean cost {mean:.4f} +- {1.96 * se:.4f} (95%)")
    print(f"closed form: J* = {sol.cost.total:.4f}, classical J = {sol.cost.classical:.4f}")
    print(f"z = {z:+.2f} standard errors")
