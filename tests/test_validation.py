"""Every class of bad input gets a package exception naming the field and index."""

from __future__ import annotations

import numpy as np
import pytest

from lqgf_opt import (
    DimensionError, Forecast, ForecastError, LqgfError, LQGSystem, ProblemFileError,
    ValidationError, parse_problem,
)

I2 = np.eye(2)


def make(**over):
    kw = dict(A=I2, B=[[0.0], [1.0]], C=I2, Q=I2, R=[[1.0]], X=I2, V=I2, horizon=4)
    kw.update(over)
    return LQGSystem.create(**kw)


def test_exception_hierarchy():
    assert issubclass(DimensionError, ValueError) and issubclass(DimensionError, LqgfError)
    assert issubclass(ForecastError, ValueError) and issubclass(ProblemFileError, ValueError)
    from lqgf_opt import MissingDependencyError, SolverError
    assert issubclass(MissingDependencyError, ImportError) and issubclass(SolverError, RuntimeError)


@pytest.mark.parametrize(
    "over,exc,fragment",
    [
        (dict(A=np.ones((2, 3))), DimensionError, "system.A"),
        (dict(B=np.ones((3, 1))), DimensionError, "system.B: Incompatible dimensions of B matrix; expected (2, any)"),
        (dict(C=np.ones((2, 3))), DimensionError, "system.C"),
        (dict(Q=np.ones((3, 3))), DimensionError, "system.Q"),
        (dict(R=np.eye(2)), DimensionError, "system.R"),
        (dict(X=np.ones(2)), DimensionError, "system.X: expected a matrix"),
        (dict(A=[I2] * 3), DimensionError, "system.A: a time-varying list must have 4 matrices, found 3"),
        (dict(C=[I2] * 4), DimensionError, "system.C: a time-varying list must have 5 matrices, found 4"),
        (dict(A=[I2, I2, np.ones((2, 3)), I2]), DimensionError, "system.A[2]"),
        (dict(Q=[I2, I2, [[1, 2], [0, 1]], I2]), ValidationError, "system.Q[2]: covariance/weight matrix is not symmetric"),
        (dict(X=[[1, 0], [0, -1]]), ValidationError, "system.X: must be positive semidefinite"),
        (dict(V=[[1, 2], [2, 1]]), ValidationError, "system.V[0]: must be positive semidefinite"),
        (dict(R=[[0.0]]), ValidationError, "system.R[0]: must be positive definite"),
        (dict(R=[[[1.0]], [[1.0]], [[-1.0]], [[1.0]]]), ValidationError, "system.R[2]: must be positive definite"),
        (dict(A=[[np.nan, 0], [0, 1]]), ValidationError, "system.A: entry (0, 0) is not finite"),
        (dict(V=[I2, I2, I2, [[np.inf, 0], [0, 1]], I2]), ValidationError, "system.V[3]: entry (0, 0) is not finite"),
        (dict(horizon=0), ValidationError, "horizon: must be at least 1"),
        (dict(horizon=2.5), ValidationError, "horizon: expected an integer"),
        (dict(A=[["a", 0], [0, 1]]), ValidationError, "system.A"),
        (dict(A=[[1, 0], [0]]), ValidationError, "system.A"),
        (dict(QT=np.ones((3, 3))), DimensionError, "system.QT"),
    ],
)
def test_bad_system(over, exc, fragment):
    with pytest.raises(exc) as info:
        make(**over)
    assert fragment in str(info.value)


def test_near_symmetric_is_accepted_and_symmetrised():
    Q = np.array([[1.0, 0.2 + 1e-12], [0.2, 1.0]])
    s = make(Q=Q)
    assert np.array_equal(s.Q[0], s.Q[0].T)


def test_near_psd_round_off_is_accepted():
    # a rank-1 PSD matrix with round-off making one eigenvalue ~ -1e-17
    v = np.array([[0.1], [0.3]])
    make(X=v @ v.T)


@pytest.mark.parametrize(
    "kw,exc,fragment",
    [
        (dict(H=0, gamma=0.5, alpha=1.0), ValidationError, "forecast.H: must be at least 1"),
        (dict(H=2, gamma=1.5, alpha=1.0), ForecastError, "forecast.gamma: must lie in [0, 1]"),
        (dict(H=2, gamma=-0.1, alpha=1.0), ForecastError, "forecast.gamma"),
        (dict(H=2, gamma=0.5, alpha=0.0), ForecastError, "forecast.alpha: must be > 0"),
        (dict(H=2, gamma=0.5, alpha=-1.0), ForecastError, "forecast.alpha"),
        (dict(H=2, gamma=float("nan"), alpha=1.0), ValidationError, "forecast.gamma: must be finite"),
        (dict(H=2, gamma=0.5, alpha=1.0, convention="centred"), ForecastError, "forecast.convention"),
    ],
)
def test_bad_window(kw, exc, fragment):
    with pytest.raises(exc) as info:
        Forecast.window(I2, horizon=4, **kw)
    assert fragment in str(info.value)


@pytest.mark.parametrize(
    "portions,fragment",
    [
        ([(2, 3, I2)], "forecast.portions[0].tau: tau=3 > t=2"),
        ([(1, 0, I2), (4, 0, I2)], "forecast.portions[1].t: t=4 is outside the horizon 0..3"),
        ([(-1, 0, I2)], "forecast.portions[0].t: must be at least 0"),
        ([(1, 0, np.ones((3, 3)))], "forecast.portions[0].cov"),
        ([(1, 0, [[1, 0], [0, -1]])], "forecast.portions[0].cov: must be positive semidefinite"),
        ([(1, 0, I2), (1, 0, I2)], "declared twice"),
        ([{"t": 1, "tau": 0}], "forecast.portions[0]: missing key(s) ['cov']"),
        ([{"t": 1, "tau": 0, "cov": I2, "when": 3}], "forecast.portions[0]: unknown key(s) ['when']"),
        ([(1, 0)], "forecast.portions[0]: expected (t, tau, cov)"),
    ],
)
def test_bad_portions(portions, fragment):
    with pytest.raises(ValidationError) as info:
        Forecast.explicit(I2, portions, horizon=4)
    assert fragment in str(info.value)


def test_reveal_after_disturbance_is_a_forecast_error():
    with pytest.raises(ForecastError):
        Forecast.explicit(I2, [(2, 3, I2)], horizon=4)


def test_bad_unforecast_list_length():
    with pytest.raises(DimensionError, match="forecast.unforecast: a time-varying list must have 4"):
        Forecast.explicit([I2] * 3, [], horizon=4)


def test_forecast_system_mismatch():
    from lqgf_opt import Problem
    with pytest.raises(DimensionError, match="horizon 5 differs"):
        Problem(make(), Forecast.none(I2, horizon=5))
    with pytest.raises(DimensionError, match="Incompatible dimensions of W matrix"):
        Problem(make(), Forecast.none(np.eye(3), horizon=4))


BASE = {
    "horizon": 3,
    "system": {"A": 1, "B": 1, "C": 1, "Q": 1, "R": 1, "X": 1, "V": 1},
    "forecast": {"model": "none", "W": 1},
}


def edit(path, value, delete=False):
    import copy
    d = copy.deepcopy(BASE)
    node = d
    for key in path[:-1]:
        node = node[key]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


@pytest.mark.parametrize(
    "data,exc,fragment",
    [
        (edit(("colour",), "red"), ProblemFileError, "problem: unknown key(s) ['colour']"),
        (edit(("system", "S"), 1), ProblemFileError, "system: unknown key(s) ['S']"),
        (edit(("system", "A"), None, delete=True), ProblemFileError, "system: missing required key(s) ['A']"),
        (edit(("horizon",), None, delete=True), ProblemFileError, "missing required key(s) ['horizon']"),
        (edit(("forecast", "model"), "oracle"), ProblemFileError, "forecast.model: must be one of"),
        (edit(("forecast", "H"), 3), ProblemFileError, "forecast (model 'none'): unknown key(s) ['H']"),
        (edit(("forecast",), {"model": "window", "W": 1, "H": 2, "gamma": 0.5}), ProblemFileError, "missing required key(s) ['alpha']"),
        (edit(("forecast",), {"model": "explicit", "unforecast": 1, "portions": {"t": 0}}), ProblemFileError, "forecast.portions: expected a list"),
        (edit(("system",), [1, 2]), ProblemFileError, "system: expected a table"),
        (edit(("horizon",), "ten"), ValidationError, "horizon: expected an integer"),
        (edit(("system", "A"), [[1, 0], [0, 1]]), DimensionError, "system.B"),
        (edit(("system", "R"), -1), ValidationError, "system.R[0]: must be positive definite"),
        ([1, 2, 3], ProblemFileError, "problem: expected a table"),
    ],
)
def test_bad_problem_dict(data, exc, fragment):
    with pytest.raises(exc) as info:
        parse_problem(data)
    assert fragment in str(info.value)


def test_round_off_negative_eigenvalues_are_clipped():
    v = np.array([[1.0], [1.0 + 1e-9]])
    X = v @ v.T - 1e-12 * np.eye(2)  # smallest eigenvalue -1e-12: within tolerance
    s = make(X=X)
    # clipped to zero; re-diagonalising the rebuilt matrix may show round-off again
    assert np.linalg.eigvalsh(s.X).min() >= -1e-15 * np.abs(s.X).max()
    assert np.linalg.eigvalsh(s.X).min() > np.linalg.eigvalsh(0.5 * (X + X.T)).min()
    # the projection moves the matrix by no more than the clipped eigenvalue
    np.testing.assert_allclose(s.X, X, rtol=0, atol=2e-12)
