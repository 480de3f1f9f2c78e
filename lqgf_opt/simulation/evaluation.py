"""Exact expected cost of a linear policy, by covariance propagation (no sampling).

For a :class:`~lqgf_opt.simulation.policies.LinearPolicy` the closed loop is linear in the
Gaussian primitives, so its state ::

    z_t = [x_t, x-hat_{t|t-1}, d_{i|t-1} for every i >= t with something handed in]

is zero-mean Gaussian.  Its covariance is propagated exactly: at step t the
portions handed in at t are added to their d_i (they are independent of z_t,
so their covariance is injected into the d_i block), then with the policy's
gains ::

    x-hat_t = L C x + (I - L C) x-hat_{t|t-1} + L v_t
    u_t     = K x-hat_t - sum_i G_{t,i} d_{i|t}
    x_{t+1} = A x + B u_t + d_{t|t} + tilde-w_t
    x-hat_{t+1|t} = A x-hat_t + B u_t + [predict] d_{t|t}

and d_{t|t} leaves the state.  The expected stage cost is
Tr(Q_t Cov x_t) + Tr(R_t Cov u_t); the total is their sum plus Tr(Q_T Cov x_T).

Since every portion of w_t is handed in by t (schedule <= t), d_{t|t} = hat-w_t.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Iterable

import numpy as np

from ..exceptions import ValidationError
from .policies import LinearPolicy, default_policy_names, linear_policy, max_lookahead, resolve_policy

if TYPE_CHECKING:
    from ..model.problem import Problem
    from ..closed_form.solution import Solution

__all__ = ["ExactCost", "ForecastValue", "evaluate_linear", "exact_cost", "evaluate_policies",
           "forecast_value"]


@dataclass(frozen=True, eq=False)
class ExactCost:
    """Exact expected cost of a linear policy.

    Attributes
    ----------
    policy : str
    total : float
        E[J].
    per_step : ndarray, shape (T+1,)
        E[x_t' Q_t x_t + u_t' R_t u_t] (t < T) and E[x_T' Q_T x_T].
    anticipative : bool
        The policy is handed some portion before its reveal time (a bound).
    """

    policy: str
    total: float
    per_step: np.ndarray
    anticipative: bool


def _tr(a: np.ndarray, b: np.ndarray) -> float:
    """Tr(a b) for square a, b."""
    return float(np.einsum("ij,ji->", a, b))


def evaluate_linear(policy: LinearPolicy) -> ExactCost:
    """Exact expected cost of a :class:`LinearPolicy` on its own system and forecast.

    Parameters
    ----------
    policy : LinearPolicy

    Returns
    -------
    ExactCost

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, solve
    >>> from lqgf_opt.simulation.policies import linear_policy
    >>> sol = solve(LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=5), Forecast.preview(1, horizon=5, H=2))
    >>> abs(evaluate_linear(linear_policy("optimal", sol)).total - sol.cost.total) < 1e-12 * sol.cost.total
    True
    """
    sysm, fc = policy.system, policy.forecast
    T, n = sysm.T, sysm.n
    A, B, C, Q, R, V = sysm.A, sysm.B, sysm.C, sysm.Q, sysm.R, sysm.V
    Wt = fc.unforecast
    eye = np.eye(n)
    # portions handed in at each step, grouped by disturbance index
    handed: list[dict[int, np.ndarray]] = [dict() for _ in range(T)]
    for i, s, cov in zip(fc.t.tolist(), policy.schedule.tolist(), fc.cov):
        cur = handed[s].get(i)
        handed[s][i] = cov if cur is None else cur + cov
    ff = [policy.feedforward(t) for t in range(T)]

    Sig = np.zeros((2 * n, 2 * n))
    Sig[:n, :n] = sysm.X
    active: list[int] = []          # order of the d_i blocks after [x, x-hat pred]
    per_step = np.zeros(T + 1)
    for t in range(T):
        # 1. inject the portions handed in at t
        new = sorted(i for i in handed[t] if i not in active)
        if new:
            dim = Sig.shape[0]
            grown = np.zeros((dim + n * len(new), dim + n * len(new)))
            grown[:dim, :dim] = Sig
            Sig = grown
            active.extend(new)
        pos = {i: 2 * n + n * j for j, i in enumerate(active)}
        for i, cov in handed[t].items():
            a = pos[i]
            Sig[a:a + n, a:a + n] += cov
        dim = Sig.shape[0]
        # 2. the step's linear maps on z = [x, x-hat pred, d...] (noise v_t separate)
        L, K = policy.L[t], policy.K[t]
        LC = L @ C[t]
        Hx = np.zeros((n, dim))              # x-hat_t
        Hx[:, :n] = LC
        Hx[:, n:2 * n] = eye - LC
        U = K @ Hx                           # u_t
        idx, gains = ff[t]
        for i, G in zip(idx.tolist(), gains):
            if i in pos:
                a = pos[i]
                U[:, a:a + n] -= G
        Uv = K @ L
        BU = B[t] @ U
        Xn = BU.copy()
        Xn[:, :n] += A[t]
        Pn = A[t] @ Hx + BU
        if t in pos:
            a = pos[t]
            Xn[:, a:a + n] += eye
            if policy.predict:
                Pn[:, a:a + n] += eye
        Nv = np.vstack([B[t] @ Uv, A[t] @ L + B[t] @ Uv])        # (2n, k), acts on v_t
        # 3. expected stage cost
        Su = U @ Sig @ U.T + Uv @ V[t] @ Uv.T
        per_step[t] = _tr(Q[t], Sig[:n, :n]) + _tr(R[t], Su)
        # 4. propagate; d_t leaves the state, the other d blocks carry over
        Tn = np.vstack([Xn, Pn])
        TS = Tn @ Sig
        keep = [j for j, i in enumerate(active) if i != t]
        kidx = (2 * n + n * np.asarray(keep, dtype=np.int64)[:, None] + np.arange(n)).reshape(-1)
        top = TS @ Tn.T + Nv @ V[t] @ Nv.T
        top[:n, :n] += Wt[t]
        cross = TS[:, kidx]
        nd = 2 * n + kidx.size
        new_sig = np.empty((nd, nd))
        new_sig[:2 * n, :2 * n] = top
        new_sig[:2 * n, 2 * n:] = cross
        new_sig[2 * n:, :2 * n] = cross.T
        new_sig[2 * n:, 2 * n:] = Sig[np.ix_(kidx, kidx)]
        Sig = 0.5 * (new_sig + new_sig.T)
        active = [active[j] for j in keep]
    per_step[T] = _tr(Q[T], Sig[:n, :n])
    return ExactCost(policy=policy.name, total=float(np.sum(per_step)), per_step=per_step,
                     anticipative=policy.anticipative)


def _solution(source: Any) -> "Solution":
    from ..model.problem import Problem
    from ..closed_form.solution import Solution
    from ..closed_form.solver import solve

    if isinstance(source, Solution):
        return source
    if isinstance(source, Problem):
        return solve(source)
    raise ValidationError(f"source: expected a Problem or a Solution, found {type(source).__name__}")


def exact_cost(source: "Problem | Solution", policy: "str | LinearPolicy" = "optimal") -> ExactCost:
    """Exact expected cost of a built-in policy (by name) or of a LinearPolicy.

    Parameters
    ----------
    source : Problem or Solution
    policy : str or LinearPolicy, default "optimal"

    Returns
    -------
    ExactCost

    Raises
    ------
    ValidationError
        Unknown name, or a policy that is not linear (only linear policies
        have an exact evaluation; simulate the others).

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, Problem, solve
    >>> prob = Problem(LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=20),
    ...                Forecast.window(1, horizon=20, H=20, gamma=0.5, alpha=1.0))
    >>> sol = solve(prob)
    >>> abs(exact_cost(sol, "classical").total - sol.cost.classical) < 1e-10 * sol.cost.classical
    True
    """
    from .policies import check_linear_policy

    sol = _solution(source)
    if isinstance(policy, LinearPolicy):
        check_linear_policy(policy, sol.system, sol.forecast)
        return evaluate_linear(policy)
    if isinstance(policy, str):
        return evaluate_linear(linear_policy(policy, sol))
    name, _, lin = resolve_policy(policy, sol, runnable=False)
    if lin is None:
        raise ValidationError(
            f"policy {name!r}: only linear policies (built-in names or LinearPolicy) have an exact "
            "evaluation; use simulate() for this one"
        )
    return evaluate_linear(lin)


def evaluate_policies(
    source: "Problem | Solution", policies: Iterable["str | LinearPolicy"] | None = None
) -> dict[str, ExactCost]:
    """Exact costs of several policies (all built-in ones by default).

    Parameters
    ----------
    source : Problem or Solution
    policies : iterable of str or LinearPolicy, optional
        Default :func:`lqgf_opt.simulation.policies.default_policy_names`.

    Returns
    -------
    dict
        Policy name -> :class:`ExactCost`, in the order asked for.

    Raises
    ------
    ValidationError
        An unknown policy name.

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, Problem
    >>> prob = Problem(LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=10),
    ...                Forecast.window(1, horizon=10, H=2, gamma=0.5, alpha=1.0))
    >>> costs = evaluate_policies(prob)
    >>> list(costs)
    ['optimal', 'classical', 'filter-only', 'truncated-1', 'truncated-2', 'earliest']
    >>> costs["earliest"].total <= costs["optimal"].total <= costs["classical"].total
    True
    """
    sol = _solution(source)
    names = list(default_policy_names(sol.forecast) if policies is None else policies)
    out: dict[str, ExactCost] = {}
    for p in names:
        res = exact_cost(sol, p)
        out[res.policy] = res
    return out


@dataclass(frozen=True)
class ForecastValue:
    """The value of the forecast and of its parts, from exact policy costs.

    Attributes
    ----------
    classical, filter_only, optimal, earliest : float
        Exact expected costs of those policies.
    truncated : dict of int to float
        h -> exact cost of truncated-h, h = 1..max lookahead.
    value : float
        classical - optimal.
    value_filter : float
        classical - filter_only: what using the forecast in the filter is worth.
    value_feedforward : float
        filter_only - optimal: what the feedforward adds.
    value_by_depth : dict of int to float
        h -> cost(truncated-(h-1)) - cost(truncated-h), with truncated-0 =
        filter-only: the worth of the h-th step of lookahead.
    value_earlier : float
        optimal - earliest: what revealing everything at t = 0 would add.
    """

    classical: float
    filter_only: float
    optimal: float
    earliest: float
    truncated: dict
    value: float
    value_filter: float
    value_feedforward: float
    value_by_depth: dict
    value_earlier: float

    def as_dict(self) -> dict[str, Any]:
        return {
            "classical": self.classical, "filter_only": self.filter_only, "optimal": self.optimal,
            "earliest": self.earliest, "truncated": {str(h): c for h, c in self.truncated.items()},
            "value": self.value, "value_filter": self.value_filter,
            "value_feedforward": self.value_feedforward,
            "value_by_depth": {str(h): c for h, c in self.value_by_depth.items()},
            "value_earlier": self.value_earlier,
        }


def forecast_value(source: "Problem | Solution") -> ForecastValue:
    """Exact value of the forecast, split into filter, feedforward and lookahead depth.

    Parameters
    ----------
    source : Problem or Solution

    Returns
    -------
    ForecastValue

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, Problem
    >>> prob = Problem(LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=10),
    ...                Forecast.window(1, horizon=10, H=2, gamma=0.5, alpha=1.0))
    >>> v = forecast_value(prob)
    >>> sorted(v.value_by_depth)
    [1, 2]
    >>> abs(v.value - (v.value_filter + v.value_feedforward)) < 1e-12 * v.classical
    True
    """
    sol = _solution(source)
    cost = {name: exact_cost(sol, name).total for name in ("classical", "filter-only", "optimal", "earliest")}
    hmax = max_lookahead(sol.forecast)
    trunc = {h: exact_cost(sol, f"truncated-{h}").total for h in range(1, hmax + 1)}
    prev = cost["filter-only"]
    depth = {}
    for h in range(1, hmax + 1):
        depth[h] = prev - trunc[h]
        prev = trunc[h]
    return ForecastValue(
        classical=cost["classical"], filter_only=cost["filter-only"], optimal=cost["optimal"],
        earliest=cost["earliest"], truncated=trunc,
        value=cost["classical"] - cost["optimal"],
        value_filter=cost["classical"] - cost["filter-only"],
        value_feedforward=cost["filter-only"] - cost["optimal"],
        value_by_depth=depth, value_earlier=cost["optimal"] - cost["earliest"],
    )
