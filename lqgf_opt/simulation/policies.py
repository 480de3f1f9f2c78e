"""Baseline policies, linear policies, and the protocol any controller implements.

Every policy is run by the same closed loop (:func:`lqgf_opt.simulation.montecarlo.simulate`)
and, when it is linear, evaluated by the same exact covariance propagation
(:func:`lqgf_opt.simulation.evaluation.exact_cost`).

Built-in policies (pass the name as a string)
---------------------------------------------
``"optimal"``
    pi*, the :class:`~lqgf_opt.OnlineController` of the closed-form solution.
``"classical"``
    Classical LQG that ignores the forecast in the filter and in the control:
    gains ``Solution.L_classical`` (filter designed for the full W_t),
    predictor ``x-hat_{t+1|t} = A_t x-hat_t + B_t u_t`` (no hat-w),
    ``u_t = K_t x-hat_t``.
``"filter-only"``
    The forecast-aware filter (``Solution.L``, predictor adds hat-w_t, which is
    fully known at t) with ``u_t = K_t x-hat_t`` (no feedforward).
``"truncated-<h>"``, h >= 1
    Uses forecasts of w_i only for i < t + h: the optimal law of the problem
    re-solved with ``forecast.truncated(h)``, in which the reveal of every
    portion of w_i is delayed to max(tau, i - h + 1).  The runnable policy
    withholds each revealed portion until then, so it is causal for the
    original problem.  Its exact cost is the closed-form J* of the truncated
    problem; with the window model (lookahead convention) ``truncated-H`` is
    ``optimal``.
``"earliest"``
    A lower bound, not a causal policy: the optimal law of the same system with
    every portion revealed at tau = 0 (``forecast.earliest()``).  As a runnable
    policy it is clairvoyant: it asks for every portion at t = 0 through
    :meth:`reveal_schedule`.

The policy protocol
-------------------
A user-supplied policy is any object with the two methods of
:class:`lqgf_opt.Policy`:

``reset(batch)``
    Start ``batch`` independent loops (``None``: one loop without batch axis).
``step(y, revealed) -> u``
    Called for t = 0..T-1 with y_t, shape (batch, k), and ``revealed``, a dict
    mapping a disturbance index i >= t to the sum of the portions of w_i handed
    to the policy at t, shape (batch, n) (zero-covariance portions are handed
    in too, as zeros).  Must return u_t with shape (batch, m); any other shape
    raises :class:`~lqgf_opt.DimensionError` naming the step.

Optional members:

``reveal_schedule(forecast) -> ndarray of int, shape (K,)``
    The step at which each declared portion (in ``forecast``'s order) is handed
    to the policy; default ``forecast.tau``.  Entries must satisfy
    0 <= s_k <= t_k.  An entry below tau_k makes the policy anticipative
    (clairvoyant): its cost is then a bound, and results say so.
``x_hat``
    An attribute or property of shape (batch, n), the current state estimate;
    recorded in Monte Carlo trajectories when present.
``name``
    A string used in results.

The policy never sees x, w or v: only y_t and the portions handed in.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Iterable, Mapping

import numpy as np

from ..closed_form.controller import BatchedPolicy, LinearLoop, OnlineController, Policy
from ..exceptions import DimensionError, ForecastError, ValidationError
from ..model.forecast import Forecast
from ..model.system import LQGSystem

if TYPE_CHECKING:
    from ..model.problem import Problem
    from ..closed_form.solution import Solution

__all__ = [
    "BUILTIN_POLICIES",
    "LinearPolicy",
    "LinearController",
    "TruncatedController",
    "EarliestController",
    "parse_policy_name",
    "default_policy_names",
    "linear_policy",
    "make_policy",
    "resolve_policy",
    "reveal_schedule_of",
    "check_schedule",
    "check_linear_policy",
    "max_lookahead",
]

#: Names accepted by :func:`parse_policy_name` (``truncated-<h>`` takes an integer h >= 1).
BUILTIN_POLICIES = ("optimal", "classical", "filter-only", "truncated-<h>", "earliest")

_TRUNC = re.compile(r"^truncated-(\d+)$")


def _frozen(arr: np.ndarray, dtype: Any = float) -> np.ndarray:
    out = np.array(arr, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


# ---------------------------------------------------------------------- names
def parse_policy_name(name: Any) -> tuple[str, int | None]:
    """Split a built-in policy name into its kind and lookahead.

    Parameters
    ----------
    name : str
        ``"optimal"``, ``"classical"``, ``"filter-only"``, ``"truncated-<h>"``
        (h >= 1) or ``"earliest"``.

    Returns
    -------
    kind : str
        The name without the lookahead (``"truncated"`` for ``truncated-<h>``).
    h : int or None
        The lookahead of ``truncated-<h>``, else None.

    Raises
    ------
    ValidationError
        Not a string, an unknown name, or h < 1.

    Examples
    --------
    >>> parse_policy_name("truncated-3")
    ('truncated', 3)
    >>> parse_policy_name("optimal")
    ('optimal', None)
    """
    if not isinstance(name, str):
        raise ValidationError(f"policy: expected a policy name (str), found {type(name).__name__}")
    if name in ("optimal", "classical", "filter-only", "earliest"):
        return name, None
    match = _TRUNC.match(name)
    if match:
        h = int(match.group(1))
        if h < 1:
            raise ValidationError(f"policy {name!r}: the lookahead h of truncated-<h> must be at least 1")
        return "truncated", h
    raise ValidationError(
        f"policy: unknown policy name {name!r}; expected one of "
        + ", ".join(BUILTIN_POLICIES) + " (e.g. truncated-2)"
    )


def max_lookahead(forecast: Forecast) -> int:
    """Smallest h with ``forecast.truncated(h)`` equal to ``forecast`` (0 without portions).

    Parameters
    ----------
    forecast : Forecast

    Returns
    -------
    int
        1 + the largest reveal lag t - tau over the declared portions.

    Examples
    --------
    >>> max_lookahead(Forecast.window([[1.0]], horizon=6, H=3, gamma=0.5, alpha=1.0))
    3
    """
    if forecast.K == 0:
        return 0
    return int(np.max(forecast.t - forecast.tau)) + 1


def default_policy_names(forecast: Forecast) -> list[str]:
    """Every built-in policy for this forecast.

    Parameters
    ----------
    forecast : Forecast

    Returns
    -------
    list of str
        optimal, classical, filter-only, truncated-1 .. truncated-<max lookahead>
        (see :func:`max_lookahead`), earliest.

    Examples
    --------
    >>> default_policy_names(Forecast.preview([[1.0]], horizon=4, H=2))
    ['optimal', 'classical', 'filter-only', 'truncated-1', 'truncated-2', 'earliest']
    """
    hmax = max_lookahead(forecast)
    return (["optimal", "classical", "filter-only"]
            + [f"truncated-{h}" for h in range(1, hmax + 1)] + ["earliest"])


# ---------------------------------------------------------------------- linear policies
@dataclass(frozen=True, eq=False)
class LinearPolicy:
    """A linear output-feedback policy with forecast feedforward.

    With d_{i|t} the sum of the portions of w_i handed to the policy at steps
    <= t (``schedule[k]`` is the step at which portion k is handed in)::

        x-hat_{0|-1} = 0
        x-hat_t      = x-hat_{t|t-1} + L_t (y_t - C_t x-hat_{t|t-1})
        u_t          = K_t x-hat_t - sum_{(t, i, G) in feedforward} G d_{i|t}
        x-hat_{t+1|t} = A_t x-hat_t + B_t u_t + [predict] d_{t|t}

    Build one with :meth:`create` (validated) or :func:`linear_policy` (the
    built-in ones).  ``d_{i|t}`` with nothing of w_i handed in by t is zero.

    Attributes
    ----------
    name : str
    system : LQGSystem
    forecast : Forecast
        The true forecast model; ``schedule`` is aligned with its portions.
    L : ndarray, shape (T, n, k)
    K : ndarray, shape (T, m, n)
    predict : bool
        Whether the predictor adds d_{t|t}.
    ff_t, ff_i : ndarray of int, shape (q,)
        Feedforward pairs (t, i), t <= i < T, sorted by (t, i).
    ff_gain : ndarray, shape (q, m, n)
    schedule : ndarray of int, shape (K,)
    """

    name: str
    system: LQGSystem
    forecast: Forecast
    L: np.ndarray
    K: np.ndarray
    predict: bool
    ff_t: np.ndarray
    ff_i: np.ndarray
    ff_gain: np.ndarray
    schedule: np.ndarray

    @classmethod
    def create(
        cls,
        system: LQGSystem,
        forecast: Forecast,
        *,
        L: Any,
        K: Any,
        predict: bool = True,
        feedforward: Iterable[tuple[int, int, Any]] | None = None,
        schedule: Any = None,
        name: str = "linear",
    ) -> "LinearPolicy":
        """Validate and build a linear policy.

        Parameters
        ----------
        system : LQGSystem
        forecast : Forecast
        L : array_like, shape (T, n, k) or (T+1, n, k)
            Filter gains (a trailing L_T, as in ``Solution.L``, is dropped).
        K : array_like, shape (T, m, n)
        predict : bool, default True
        feedforward : iterable of (t, i, G), optional
            G has shape (m, n) and acts on d_{i|t}; needs t <= i < T, each
            pair at most once.
        schedule : array_like of int, shape (K,), optional
            Step at which each portion is handed in; default ``forecast.tau``.
            Needs 0 <= schedule[k] <= forecast.t[k].
        name : str

        Returns
        -------
        LinearPolicy

        Raises
        ------
        DimensionError
            A gain or the schedule has the wrong shape.
        ValidationError
            Non-finite gains, a pair outside t <= i < T, a duplicate pair, or a
            schedule entry outside 0..t_k.

        Examples
        --------
        >>> sys = LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=3)
        >>> fc = Forecast.none(1, horizon=3)
        >>> zero = LinearPolicy.create(sys, fc, L=np.zeros((3, 1, 1)), K=np.zeros((3, 1, 1)), name="zero")
        >>> zero.anticipative
        False
        """
        forecast.check_against(system.T, system.n)
        T, n, m, k = system.T, system.n, system.m, system.k
        L = np.asarray(L, dtype=float)
        if L.ndim == 3 and L.shape[0] == T + 1:
            L = L[:T]
        if L.shape != (T, n, k):
            raise DimensionError(f"policy.L: expected shape ({T}, {n}, {k}), found {L.shape}")
        K = np.asarray(K, dtype=float)
        if K.shape != (T, m, n):
            raise DimensionError(f"policy.K: expected shape ({T}, {m}, {n}), found {K.shape}")
        for label, arr in (("policy.L", L), ("policy.K", K)):
            if not np.all(np.isfinite(arr)):
                bad = int(np.argwhere(~np.isfinite(arr))[0][0])
                raise ValidationError(f"{label}[{bad}]: contains NaN or inf")
        ts, is_, gs = [], [], []
        for j, item in enumerate(feedforward or ()):
            try:
                tj, ij, gj = item
            except (TypeError, ValueError):
                raise ValidationError(f"policy.feedforward[{j}]: expected a triple (t, i, G)") from None
            tj, ij = _index(tj, f"policy.feedforward[{j}].t"), _index(ij, f"policy.feedforward[{j}].i")
            if not tj <= ij < T:
                raise ValidationError(
                    f"policy.feedforward[{j}]: pair (t={tj}, i={ij}) needs t <= i < T={T}"
                )
            gj = np.asarray(gj, dtype=float)
            if gj.shape != (m, n):
                raise DimensionError(f"policy.feedforward[{j}].G: expected shape ({m}, {n}), found {gj.shape}")
            if not np.all(np.isfinite(gj)):
                raise ValidationError(f"policy.feedforward[{j}].G: contains NaN or inf")
            ts.append(tj)
            is_.append(ij)
            gs.append(gj)
        ff_t = np.array(ts, dtype=np.int64)
        ff_i = np.array(is_, dtype=np.int64)
        ff_g = np.stack(gs) if gs else np.zeros((0, m, n))
        order = np.lexsort((ff_i, ff_t))
        ff_t, ff_i, ff_g = ff_t[order], ff_i[order], ff_g[order]
        if ff_t.size > 1:
            dup = np.nonzero((ff_t[1:] == ff_t[:-1]) & (ff_i[1:] == ff_i[:-1]))[0]
            if dup.size:
                d = dup[0]
                raise ValidationError(
                    f"policy.feedforward: pair (t={ff_t[d]}, i={ff_i[d]}) is given twice; add the gains"
                )
        sched = check_schedule(schedule, forecast, "policy.schedule")
        return cls(
            name=str(name), system=system, forecast=forecast, L=_frozen(L), K=_frozen(K),
            predict=bool(predict), ff_t=_frozen(ff_t, np.int64), ff_i=_frozen(ff_i, np.int64),
            ff_gain=_frozen(ff_g), schedule=_frozen(sched, np.int64),
        )

    @classmethod
    def _from_arrays(cls, name, system, forecast, L, K, predict, ff_t, ff_i, ff_gain, schedule):
        # arrays coming from a Solution are already validated and sorted by (t, i)
        return cls(
            name=name, system=system, forecast=forecast, L=_frozen(L[: system.T]), K=_frozen(K),
            predict=bool(predict), ff_t=_frozen(ff_t, np.int64), ff_i=_frozen(ff_i, np.int64),
            ff_gain=_frozen(ff_gain), schedule=_frozen(schedule, np.int64),
        )

    @property
    def anticipative(self) -> bool:
        """True when some portion is handed in before it is revealed (a clairvoyant bound)."""
        return bool(np.any(self.schedule < self.forecast.tau))

    def reveal_schedule(self, forecast: Forecast | None = None) -> np.ndarray:
        """The schedule (a copy); see the protocol in :mod:`lqgf_opt.simulation.policies`."""
        return np.array(self.schedule)

    def feedforward(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Indices i and gains G of step t, shapes (q,) and (q, m, n)."""
        sel = self.ff_t == t
        return self.ff_i[sel], self.ff_gain[sel]

    def controller(self) -> "LinearController":
        """A runnable :class:`LinearController` (the Policy protocol) for this policy."""
        return LinearController(self)


def _index(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValidationError(f"{name}: expected an integer, found {value!r}")
    if value < 0:
        raise ValidationError(f"{name}: must be >= 0, found {value}")
    return int(value)


def check_schedule(schedule: Any, forecast: Forecast, name: str) -> np.ndarray:
    """Validate a reveal schedule against ``forecast``.

    Parameters
    ----------
    schedule : array_like of int, shape (K,), or None
        Step at which each portion is handed in; None gives ``forecast.tau``.
    forecast : Forecast
    name : str
        Field name used in error messages.

    Returns
    -------
    ndarray of int64, shape (K,)

    Raises
    ------
    DimensionError
        Wrong length.
    ValidationError
        Non-integers, or an entry outside 0..t_k.

    Examples
    --------
    >>> fc = Forecast.preview([[1.0]], horizon=3, H=2)
    >>> check_schedule(None, fc, "s").tolist()
    [0, 0, 1]
    """
    if schedule is None:
        return np.array(forecast.tau, dtype=np.int64)
    try:
        arr = np.asarray(schedule)
    except Exception as exc:  # noqa: BLE001 - any conversion failure is bad input
        raise ValidationError(f"{name}: not an array of integers ({exc})") from None
    if arr.shape != (forecast.K,):
        raise DimensionError(f"{name}: expected shape ({forecast.K},) (one step per portion), found {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        if not (np.issubdtype(arr.dtype, np.floating) and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr))):
            raise ValidationError(f"{name}: entries must be integers, found dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    bad = np.nonzero((arr < 0) | (arr > forecast.t))[0]
    if bad.size:
        j = bad[0]
        raise ValidationError(
            f"{name}[{j}]: portion (t={forecast.t[j]}, tau={forecast.tau[j]}) handed in at step {arr[j]}; "
            f"needs 0 <= step <= t={forecast.t[j]}"
        )
    return arr


def check_linear_policy(policy: LinearPolicy, system: LQGSystem, forecast: Forecast) -> None:
    """Raise unless ``policy`` was built for this system's dimensions and this forecast's portions.

    Parameters
    ----------
    policy : LinearPolicy
    system : LQGSystem
    forecast : Forecast

    Raises
    ------
    DimensionError
        Different horizon or dimensions.
    ForecastError
        Different declared portions (the schedule would be misaligned).

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, solve
    >>> sysm = LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=3)
    >>> lp = linear_policy("optimal", solve(sysm, Forecast.preview(1, horizon=3, H=2)))
    >>> check_linear_policy(lp, sysm, Forecast.none(1, horizon=3))
    Traceback (most recent call last):
    ...
    lqgf_opt.exceptions.ForecastError: policy 'optimal': built for a forecast with other portions (3 declared, the problem has 0)
    """
    ps = policy.system
    if (ps.T, ps.n, ps.m, ps.k) != (system.T, system.n, system.m, system.k):
        raise DimensionError(
            f"policy {policy.name!r}: built for T={ps.T}, n={ps.n}, m={ps.m}, k={ps.k}; "
            f"the problem has T={system.T}, n={system.n}, m={system.m}, k={system.k}"
        )
    pf = policy.forecast
    if pf is not forecast and not (pf.K == forecast.K and np.array_equal(pf.t, forecast.t)
                                   and np.array_equal(pf.tau, forecast.tau)):
        raise ForecastError(
            f"policy {policy.name!r}: built for a forecast with other portions "
            f"({pf.K} declared, the problem has {forecast.K})"
        )


def reveal_schedule_of(policy: Any, forecast: Forecast, name: str = "policy") -> np.ndarray:
    """The validated reveal schedule of any policy object.

    Parameters
    ----------
    policy : object
        Its optional ``reveal_schedule(forecast)`` is called; without one the
        schedule is ``forecast.tau``.
    forecast : Forecast
    name : str
        Used in error messages.

    Returns
    -------
    ndarray of int64, shape (K,)

    Raises
    ------
    DimensionError, ValidationError
        See :func:`check_schedule`.

    Examples
    --------
    >>> fc = Forecast.preview([[1.0]], horizon=3, H=2)
    >>> reveal_schedule_of(object(), fc).tolist()
    [0, 0, 1]
    """
    fn = getattr(policy, "reveal_schedule", None)
    if fn is None:
        return np.array(forecast.tau, dtype=np.int64)
    return check_schedule(fn(forecast), forecast, f"{name}.reveal_schedule")


def _solve(system: LQGSystem, forecast: Forecast) -> "Solution":
    from ..closed_form.solver import solve

    return solve(system, forecast)


def linear_policy(name: str, solution: "Solution") -> LinearPolicy:
    """The :class:`LinearPolicy` of a built-in policy for ``solution``'s problem.

    Parameters
    ----------
    name : str
        See :data:`BUILTIN_POLICIES`.
    solution : Solution
        Closed-form solution of the original problem.

    Returns
    -------
    LinearPolicy

    Raises
    ------
    ValidationError
        Unknown name.

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, solve
    >>> sys = LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=4)
    >>> sol = solve(sys, Forecast.preview(1, horizon=4, H=2))
    >>> linear_policy("truncated-1", sol).schedule.tolist()
    [0, 1, 2, 3]
    """
    kind, h = parse_policy_name(name)
    sysm, fc = solution.system, solution.forecast
    tau = np.array(fc.tau)
    if kind == "optimal":
        return LinearPolicy._from_arrays(name, sysm, fc, solution.L, solution.K, True,
                                         solution.ff_t, solution.ff_i, solution.ff_gain, tau)
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, sysm.m, sysm.n)))
    if kind == "classical":
        return LinearPolicy._from_arrays(name, sysm, fc, solution.L_classical, solution.K, False, *empty, tau)
    if kind == "filter-only":
        return LinearPolicy._from_arrays(name, sysm, fc, solution.L, solution.K, True, *empty, tau)
    if kind == "truncated":
        sol_h = _solve(sysm, fc.truncated(h))
        sched = np.maximum(tau, np.asarray(fc.t) - h + 1)
        return LinearPolicy._from_arrays(name, sysm, fc, sol_h.L, sol_h.K, True,
                                         sol_h.ff_t, sol_h.ff_i, sol_h.ff_gain, sched)
    # earliest
    sol_e = _solve(sysm, fc.earliest())
    return LinearPolicy._from_arrays(name, sysm, fc, sol_e.L, sol_e.K, True,
                                     sol_e.ff_t, sol_e.ff_i, sol_e.ff_gain, np.zeros_like(tau))


def make_policy(name: str, solution: "Solution") -> Policy:
    """A runnable policy (the :class:`lqgf_opt.Policy` protocol) for a built-in name.

    Parameters
    ----------
    name : str
        See :data:`BUILTIN_POLICIES`.
    solution : Solution
        Closed-form solution of the original problem.

    Returns
    -------
    Policy
        ``optimal``: the :class:`~lqgf_opt.OnlineController`; ``truncated-<h>``:
        a :class:`TruncatedController`; ``earliest``: an :class:`EarliestController`;
        ``classical`` and ``filter-only``: a :class:`LinearController`.

    Raises
    ------
    ValidationError
        Unknown name.

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, solve
    >>> sol = solve(LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=4), Forecast.preview(1, horizon=4, H=2))
    >>> type(make_policy("truncated-1", sol)).__name__
    'TruncatedController'
    """
    kind, h = parse_policy_name(name)
    if kind == "optimal":
        return OnlineController(solution)
    if kind == "truncated":
        return TruncatedController(solution, h)
    if kind == "earliest":
        return EarliestController(solution)
    return LinearController(linear_policy(name, solution))


def resolve_policy(
    policy: Any, solution: "Solution | None", *, runnable: bool = True
) -> tuple[str, Any, LinearPolicy | None]:
    """Turn a policy argument into (name, runnable policy, LinearPolicy or None).

    Parameters
    ----------
    policy : str, LinearPolicy or Policy
        A built-in name, a linear policy, or any object with ``reset`` and ``step``.
    solution : Solution or None
        Needed for built-in names.
    runnable : bool, default True
        Build the runnable policy of a built-in name (else None is returned in
        its place; the LinearPolicy is always built for names).

    Returns
    -------
    name : str
    policy : Policy or None
    linear : LinearPolicy or None
        None for a user-supplied object.

    Raises
    ------
    ValidationError
        Unknown name, or an object without ``reset``/``step``.

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, solve
    >>> sol = solve(LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=3), Forecast.preview(1, horizon=3, H=2))
    >>> name, runnable, linear = resolve_policy("classical", sol)
    >>> name, type(runnable).__name__, linear.predict
    ('classical', 'LinearController', False)
    """
    if isinstance(policy, str):
        parse_policy_name(policy)
        if solution is None:
            raise ValidationError(f"policy {policy!r}: a built-in policy needs the problem's solution")
        return policy, (make_policy(policy, solution) if runnable else None), linear_policy(policy, solution)
    if isinstance(policy, LinearPolicy):
        return policy.name, policy.controller(), policy
    if isinstance(policy, LinearController):
        return policy.name, policy, policy.policy
    if callable(getattr(policy, "reset", None)) and callable(getattr(policy, "step", None)):
        name = getattr(policy, "name", None)
        return (name if isinstance(name, str) else type(policy).__name__), policy, None
    raise ValidationError(
        "policy: expected a built-in policy name (" + ", ".join(BUILTIN_POLICIES)
        + "), a LinearPolicy, or an object with reset(batch) and step(y, revealed) methods; "
        f"found {type(policy).__name__}"
    )


# ---------------------------------------------------------------------- runnable policies
class LinearController(LinearLoop):
    """Run a :class:`LinearPolicy` step by step (the :class:`lqgf_opt.Policy` protocol).

    Portions are handed in according to ``policy.schedule``
    (:meth:`reveal_schedule`); the simulator honours it.

    Parameters
    ----------
    policy : LinearPolicy

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, solve
    >>> sol = solve(LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=3), Forecast.none(1, horizon=3))
    >>> ctrl = linear_policy("classical", sol).controller()
    >>> ctrl.reset(2)
    >>> ctrl.step(np.ones((2, 1)), {}).shape
    (2, 1)
    """

    def __init__(self, policy: LinearPolicy) -> None:
        self.policy = policy
        self.name = policy.name
        sysm = policy.system
        self._n, self._m, self._k, self._T = sysm.n, sysm.m, sysm.k, sysm.T
        fc = policy.forecast
        self._declared: list[set[int]] = [set() for _ in range(self._T)]
        for i, s in zip(fc.t.tolist(), policy.schedule.tolist()):
            self._declared[s].add(i)
        self._ff = [policy.feedforward(t) for t in range(self._T)]
        self.reset()

    def reset(self, batch: int | None = None) -> None:
        """Start a new run: x-hat_{0|-1} = 0, nothing handed in."""
        self._reset_state(batch)

    def reveal_schedule(self, forecast: Forecast | None = None) -> np.ndarray:
        """``policy.schedule``: the step at which each portion is to be handed in."""
        return self.policy.reveal_schedule(forecast)

    def step(self, y: Any, revealed: Mapping[int, Any] | None = None) -> np.ndarray:
        """Consume y_t and the portions handed in at t; return u_t.

        Raises
        ------
        ForecastError
            A key no portion is scheduled for at this step.
        DimensionError
            Wrong shapes, or the horizon is reached.
        """
        t = self._check_step()
        pol, sysm = self.policy, self.policy.system
        y = self._vector(y, self._k, f"y[{t}]")
        self._take(t, revealed or {}, self._declared[t], "scheduled for this step")
        idx, gains = self._ff[t]
        u = self._advance(t, y, sysm.C[t], pol.L[t], pol.K[t], idx, gains, sysm.A[t], sysm.B[t],
                          predict=pol.predict)
        return u


class TruncatedController(BatchedPolicy):
    """``truncated-<h>``: the optimal law of ``forecast.truncated(h)``, made causal.

    Portions arrive at their true reveal time tau; the controller withholds a
    portion of w_i until max(tau, i - h + 1) and then hands it to an
    :class:`~lqgf_opt.OnlineController` of the truncated problem.

    Parameters
    ----------
    solution : Solution
        Solution of the original problem.
    h : int
        Lookahead, h >= 1.

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, solve
    >>> sol = solve(LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=3), Forecast.preview(1, horizon=3, H=3))
    >>> ctrl = TruncatedController(sol, 1)
    >>> ctrl.reset()
    >>> ctrl.step([0.0], {0: [1.0], 1: [0.5], 2: [0.2]}).shape   # w_1, w_2 held back
    (1,)
    """

    def __init__(self, solution: "Solution", h: int) -> None:
        if isinstance(h, bool) or not isinstance(h, (int, np.integer)) or h < 1:
            raise ValidationError(f"h: must be an integer >= 1, found {h!r}")
        self.h = int(h)
        self.name = f"truncated-{self.h}"
        fc = solution.forecast
        self.inner = OnlineController(_solve(solution.system, fc.truncated(self.h)))
        self._n, self._T = solution.system.n, solution.system.T
        self._declared: list[set[int]] = [set() for _ in range(self._T)]
        for i, tau in zip(fc.t.tolist(), fc.tau.tolist()):
            self._declared[tau].add(i)
        self.reset()

    def reset(self, batch: int | None = None) -> None:
        """Start a new run; nothing held."""
        self._start(batch)
        self.inner.reset(batch)
        self._held: dict[int, dict[int, np.ndarray]] = {}

    @property
    def x_hat(self) -> np.ndarray:
        """The inner controller's x-hat_t."""
        return self.inner.x_hat

    def step(self, y: Any, revealed: Mapping[int, Any] | None = None) -> np.ndarray:
        """Hold back what the lookahead does not cover, release what is due, step.

        Raises
        ------
        ForecastError
            A key with no portion declared at this step.
        DimensionError
            Wrong shapes, or the horizon is reached.
        """
        t = self._check_step()
        for i, val in (revealed or {}).items():
            if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or int(i) not in self._declared[t]:
                raise ForecastError(f"revealed[{i!r}] at step {t}: no portion of w_{i} is declared with tau={t}")
            i = int(i)
            v = self._vector(val, self._n, f"revealed[{i}] at step {t}")
            due = self._held.setdefault(max(t, i - self.h + 1), {})
            due[i] = due[i] + v if i in due else v.copy()
        u = self.inner.step(y, self._held.pop(t, {}))
        self._t = t + 1
        return u


class EarliestController(BatchedPolicy):
    """``earliest``: the optimal law with every portion revealed at tau = 0.

    Clairvoyant: :meth:`reveal_schedule` asks for every portion at t = 0, so
    its cost is a lower bound on what any causal policy achieves.

    Parameters
    ----------
    solution : Solution
        Solution of the original problem.

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, solve
    >>> sol = solve(LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=3), Forecast.preview(1, horizon=3, H=1))
    >>> EarliestController(sol).reveal_schedule(sol.forecast).tolist()
    [0, 0, 0]
    """

    name = "earliest"

    def __init__(self, solution: "Solution") -> None:
        self.forecast = solution.forecast
        self.inner = OnlineController(_solve(solution.system, solution.forecast.earliest()))
        self._T = solution.system.T
        self.reset()

    def reset(self, batch: int | None = None) -> None:
        """Start a new run."""
        self._start(batch)
        self.inner.reset(batch)

    @property
    def x_hat(self) -> np.ndarray:
        """The inner controller's x-hat_t."""
        return self.inner.x_hat

    def reveal_schedule(self, forecast: Forecast | None = None) -> np.ndarray:
        """Every portion at step 0."""
        return np.zeros(self.forecast.K, dtype=np.int64)

    def step(self, y: Any, revealed: Mapping[int, Any] | None = None) -> np.ndarray:
        """Step the inner controller (all portions are expected at t = 0)."""
        t = self._check_step()
        u = self.inner.step(y, revealed)
        self._t = t + 1
        return u
