"""python-control interop: state-space models in, stationary controllers out.

Needs the ``control`` extra (``pip install 'lqgf-opt[control]'``); python-control
is imported only when a function here that needs it is called.

Signal names (python-control ``StateSpace`` labels):

- ``y[i]``: the measurement, ``u[i]``: the input;
- ``r<l>[i]``: the portion of w_{t+l} revealed at t (one block per declared lag l);
- ``wt[i]``: tilde-w_t, the part of w_t never revealed; ``v[i]``: the measurement noise;
- ``x[i]``: the plant state.

The controller is the stationary optimal law (``docs/theory.md``, §12) with state
[x-hat_{t|t-1}, hat-w_{t+j|t-1} for j = 0..D-2]; it has a direct feedthrough
from y_t and from the portions revealed at t to u_t (x-hat_t uses y_t).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..exceptions import ValidationError, missing_dependency
from ..model.statespace import from_statespace

__all__ = ["from_statespace", "controller_matrices", "controller_statespace", "plant_statespace",
           "closed_loop_statespace", "loop_noise", "loop_cost"]


def _control():
    try:
        import control
    except ModuleNotFoundError:
        raise missing_dependency("control", "control") from None
    return control


def _check_solution(solution: Any) -> None:
    if not getattr(solution, "stationary", False):
        raise ValidationError("solution: expected a stationary solution (solve a problem with "
                              "horizon='infinite'); a finite-horizon controller is time-varying")


def _names(prefix: str, size: int) -> list[str]:
    return [f"{prefix}[{i}]" for i in range(size)]


def controller_matrices(solution: Any, policy: str = "optimal"):
    """(A, B, C, D) of the stationary controller: inputs [y; r_l ...], output u.

    Parameters
    ----------
    solution : StationarySolution
    policy : str, default "optimal"
        Any policy of :class:`~lqgf_opt.closed_form.stationary_controller.StationaryController`.

    Returns
    -------
    tuple of ndarray
        Shapes (ns, ns), (ns, k + K n), (m, ns), (m, k + K n) with
        ns = n (1 + D - 1) and K the number of declared lags.
    """
    from ..closed_form.stationary_controller import policy_gains

    _check_solution(solution)
    s, fc = solution.system, solution.forecast
    n, k = s.n, s.k
    _, L, G, predict = policy_gains(solution, policy)
    D = G.shape[0]
    E = D - 1
    ns, ni = n + E * n, k + fc.K * n
    Ds = np.zeros((D, n, ns))
    Di = np.zeros((D, n, ni))
    for j in range(E):
        Ds[j][:, n + j * n: n + (j + 1) * n] = np.eye(n)
    for q, lag in enumerate(fc.lags.tolist()):
        Di[lag][:, k + q * n: k + (q + 1) * n] = np.eye(n)
    Hs = np.zeros((n, ns))
    Hs[:, :n] = np.eye(n) - L @ s.C
    Hi = np.zeros((n, ni))
    Hi[:, :k] = L
    Cc = solution.K @ Hs - np.einsum("jmn,jnz->mz", G, Ds)
    Dc = solution.K @ Hi - np.einsum("jmn,jnz->mz", G, Di)
    Ac = np.zeros((ns, ns))
    Bc = np.zeros((ns, ni))
    Ac[:n] = s.A @ Hs + s.B @ Cc + (Ds[0] if predict else 0.0)
    Bc[:n] = s.A @ Hi + s.B @ Dc + (Di[0] if predict else 0.0)
    for j in range(E):
        Ac[n + j * n: n + (j + 1) * n] = Ds[j + 1]
        Bc[n + j * n: n + (j + 1) * n] = Di[j + 1]
    return Ac, Bc, Cc, Dc


def _forecast_names(solution: Any) -> list[str]:
    n = solution.system.n
    return [name for lag in solution.forecast.lags.tolist() for name in _names(f"r{lag}", n)]


def controller_statespace(solution: Any, policy: str = "optimal", *, dt: Any = True, name: str = "lqgf"):
    """The stationary controller as a discrete-time python-control ``StateSpace``.

    Parameters
    ----------
    solution : StationarySolution
    policy : str, default "optimal"
    dt : True or float, default True
        Timebase of the result (True: discrete, unspecified period).
    name : str

    Returns
    -------
    control.StateSpace
        Inputs ``y[i]`` then ``r<l>[i]`` for each declared lag l; outputs ``u[i]``.

    Raises
    ------
    MissingDependencyError
        python-control is not installed.
    ValidationError
        ``solution`` is not stationary.

    Examples
    --------
    >>> from lqgf_opt import load_problem, solve                                 # doctest: +SKIP
    >>> ctrl = controller_statespace(solve(load_problem("examples/robot_stationary.json")))  # doctest: +SKIP
    >>> ctrl.ninputs, ctrl.noutputs                                              # doctest: +SKIP
    (44, 2)
    """
    ct = _control()
    if dt is False or dt == 0:
        raise ValidationError("dt: the controller is discrete-time; give dt=True or a sampling period")
    A, B, C, D = controller_matrices(solution, policy)
    s = solution.system
    states = _names("xhat", s.n) + [f"what{j}[{i}]" for j in range((A.shape[0] - s.n) // s.n)
                                    for i in range(s.n)]
    return ct.ss(A, B, C, D, dt, inputs=_names("y", s.k) + _forecast_names(solution),
                 outputs=_names("u", s.m), states=states, name=name)


def plant_statespace(solution: Any, *, dt: Any = True, name: str = "plant"):
    """The plant with its forecast delay line, as a discrete-time python-control ``StateSpace``.

    State [x_t, f_j for j = 0..D-2], f_j the portions of w_{t+j} revealed before t::

        x_{t+1} = A x_t + B u_t + tilde-w_t + f_0 + r_0
        f_j^+   = f_{j+1} + r_{j+1}        (r_l = 0 for an undeclared lag)
        y_t     = C x_t + v_t

    Inputs ``u``, ``wt``, ``v``, ``r<l>``; outputs ``y`` and ``x``.
    """
    ct = _control()
    _check_solution(solution)
    s, fc = solution.system, solution.forecast
    n, m, k = s.n, s.m, s.k
    D = max(fc.max_lag + 1, 1)
    E = D - 1
    ns = n + E * n
    ni = m + n + k + fc.K * n
    A = np.zeros((ns, ns))
    B = np.zeros((ns, ni))
    A[:n, :n] = s.A
    B[:n, :m] = s.B
    B[:n, m:m + n] = np.eye(n)
    if E:
        A[:n, n:2 * n] = np.eye(n)
    for j in range(E - 1):
        A[n + j * n: n + (j + 1) * n, n + (j + 1) * n: n + (j + 2) * n] = np.eye(n)
    off = m + n + k
    for q, lag in enumerate(fc.lags.tolist()):
        cols = slice(off + q * n, off + (q + 1) * n)
        row = 0 if lag == 0 else n + (lag - 1) * n     # r_l enters f_{l-1}^+ (or x^+ for l = 0)
        B[row: row + n, cols] = np.eye(n)
    C = np.zeros((k + n, ns))
    Dm = np.zeros((k + n, ni))
    C[:k, :n] = s.C
    Dm[:k, m + n: m + n + k] = np.eye(k)
    C[k:, :n] = np.eye(n)
    inputs = _names("u", m) + _names("wt", n) + _names("v", k) + _forecast_names(solution)
    return ct.ss(A, B, C, Dm, dt, inputs=inputs, outputs=_names("y", k) + _names("x", n),
                 states=_names("xp", n) + [f"f{j}[{i}]" for j in range(E) for i in range(n)], name=name)


def closed_loop_statespace(solution: Any, policy: str = "optimal", *, dt: Any = True):
    """Plant and controller connected by python-control's ``interconnect``.

    Inputs ``wt``, ``v``, ``r<l>`` (the noise, in this order); outputs ``x`` then ``u``.
    Simulate it with ``control.forced_response``; the per-step cost is the
    time average of x' Q x + u' R u.
    """
    ct = _control()
    plant = plant_statespace(solution, dt=dt)
    ctrl = controller_statespace(solution, policy, dt=dt)
    s = solution.system
    ext = _names("wt", s.n) + _names("v", s.k) + _forecast_names(solution)
    conns = [[f"plant.{u}", f"lqgf.{u}"] for u in _names("u", s.m)]
    conns += [[f"lqgf.{y}", f"plant.{y}"] for y in _names("y", s.k)]
    inplist = [[f"plant.{sig}"] + ([f"lqgf.{sig}"] if sig.startswith("r") else []) for sig in ext]
    outlist = [f"plant.{x}" for x in _names("x", s.n)] + [f"lqgf.{u}" for u in _names("u", s.m)]
    return ct.interconnect([plant, ctrl], connections=conns, inplist=inplist, outlist=outlist,
                           inputs=ext, outputs=_names("x", s.n) + _names("u", s.m), name="closed_loop")


def loop_noise(solution: Any, steps: int, rng: np.random.Generator) -> np.ndarray:
    """Noise for :func:`closed_loop_statespace`, shape (inputs, steps): wt, v, r<l> with the model's covariances.

    Parameters
    ----------
    solution : StationarySolution
    steps : int
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, shape (n + k + K n, steps)
        Ready for ``control.forced_response(loop, T=np.arange(steps), U=...)``.
    """
    from ..simulation.montecarlo.noise import psd_factors

    _check_solution(solution)
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValidationError(f"steps: must be a positive integer, found {steps!r}")
    s, fc = solution.system, solution.forecast
    parts = psd_factors(fc.unforecast[None]) + psd_factors(s.V[None])
    parts += psd_factors(fc.cov) if fc.K else []
    rows = [F @ rng.standard_normal((F.shape[1], int(steps))) for F in parts]
    return np.concatenate(rows, axis=0)


def loop_cost(solution: Any, response: Any, burn_in: int = 0) -> float:
    """Time average of x' Q x + u' R u over a ``forced_response`` of the closed loop, after ``burn_in`` steps."""
    s = solution.system
    out = np.asarray(response.outputs)
    x, u = out[: s.n, burn_in:], out[s.n: s.n + s.m, burn_in:]
    if x.shape[1] == 0:
        raise ValidationError(f"burn_in: {burn_in} leaves no step of the response")
    return float(np.mean(np.einsum("it,ij,jt->t", x, s.Q, x) + np.einsum("it,ij,jt->t", u, s.R, u)))
