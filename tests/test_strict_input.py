"""Strict numeric input through the Python API (issue 8, item 4).

Strings, booleans, null and complex numbers are errors that name the field
and the index; per-step lists of bare numbers are 1 x 1 matrices.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from lqgf_opt import DimensionError, Forecast, LQGSystem, ValidationError, parse_problem, solve


def scalar_system(**over):
    kw = dict(A=1.0, B=1.0, C=1.0, Q=1.0, R=0.1, X=1.0, V=0.01, horizon=4)
    kw.update(over)
    return LQGSystem.create(**kw)


@pytest.fixture(autouse=True)
def no_warnings():
    # a ComplexWarning or RuntimeWarning before the error is itself a defect
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


@pytest.mark.parametrize(
    "over,fragment",
    [
        (dict(A=np.array([[1 + 2j]])), "system.A: entry (0, 0) is a complex number ((1+2j))"),
        (dict(A=np.array([[1 + 0j]])), "system.A: has a complex dtype; only real matrices are supported"),
        (dict(A=[[complex(1, 1)]]), "system.A: entry (0, 0) is a complex number ((1+1j))"),
        (dict(Q=np.array([[True]])), "system.Q: entry (0, 0) is a boolean"),
        (dict(Q=[[np.True_]]), "system.Q: entry (0, 0) is a boolean (true)"),
        (dict(R=np.array([["0.1"]])), "system.R: entry (0, 0) is a string"),
        (dict(R=np.array([[None]], dtype=object)), "system.R: entry (0, 0) is null"),
        (dict(R=np.array([[0.1, "x"]], dtype=object)), "system.R: entry (0, 1) is the string 'x'"),
        (dict(X=np.datetime64("2020-01-01")), "system.X: expected a number or a matrix, found a value of type datetime64"),
        (dict(V=[0.01, 0.01, True, 0.01, 0.01]), "system.V[2]: expected a number or a matrix, found a boolean (true)"),
        (dict(V=[[[0.01]]] * 4 + [[["0.01"]]]), "system.V[4]: entry (0, 0) is the string '0.01'"),
        (dict(A=np.ones((4, 1, 1)) * 1e200), "system.A[0]: entry (0, 0) = 1e+200 is too large"),
        (dict(B=np.array([1.0, np.nan, 1.0, 1.0])), "system.B[1]: entry (0, 0) is not finite (nan)"),
    ],
)
def test_rejected(over, fragment):
    with pytest.raises(ValidationError) as info:
        scalar_system(**over)
    assert fragment in str(info.value)


def test_complex_portion_covariance_rejected():
    with pytest.raises(ValidationError, match=r"forecast.portions\[0\].cov: entry \(0, 0\) is a complex"):
        Forecast.explicit(0.1, [(1, 0, np.array([[0.1 + 1j]]))], horizon=4)


def test_per_step_bare_numbers_are_1x1_matrices():
    V = [0.01, 0.02, 0.0, 0.04, 0.05]           # T + 1 of them
    R = np.array([0.1, 0.2, 0.3, 0.4])           # a 1-D array works the same way
    flat = scalar_system(V=V, R=R)
    nested = scalar_system(V=[[[v]] for v in V], R=[[[r]] for r in R])
    assert_array_equal(flat.V, nested.V)
    assert_array_equal(flat.R, nested.R)
    assert flat.V.shape == (5, 1, 1) and not flat.is_time_invariant
    # and through a problem file, with a per-step W of bare numbers
    prob = parse_problem({
        "horizon": 4,
        "system": {"A": 1, "B": 1, "C": 1, "Q": 1, "R": [0.1, 0.2, 0.3, 0.4], "X": 1, "V": V},
        "forecast": {"model": "window", "W": [0.1, 0.2, 0.1, 0.2], "H": 2, "gamma": 0.5, "alpha": 1.0},
    })
    assert_array_equal(prob.forecast.total[:, 0, 0], [0.1, 0.2, 0.1, 0.2])
    ref = solve(
        LQGSystem.create(1, 1, 1, 1, [[[r]] for r in R], 1, [[[v]] for v in V], horizon=4),
        Forecast.window([[[w]] for w in (0.1, 0.2, 0.1, 0.2)], horizon=4, H=2, gamma=0.5, alpha=1.0),
    )
    assert solve(prob).cost.total == ref.cost.total  # the same numbers, so bit-identical


def test_bare_number_list_for_a_matrix_field_names_the_fix():
    with pytest.raises(DimensionError, match=r"system.Q: a flat list of numbers is read as per-step 1 x 1"):
        LQGSystem.create(np.eye(2), [[0.0], [1.0]], np.eye(2), [1, 1, 1, 1], 1, np.eye(2), np.eye(2), horizon=4)


def test_numeric_types_still_accepted():
    s = scalar_system(A=np.float32(1.0), B=np.int64(1), Q=[[np.float64(2.0)]], X=np.array(1.0),
                      R=np.array([[1]], dtype=np.int8))
    assert s.A.dtype == float and s.Q[0, 0, 0] == 2.0 and s.R[0, 0, 0] == 1.0
    from fractions import Fraction
    assert scalar_system(R=Fraction(1, 4)).R[0, 0, 0] == 0.25


def test_large_but_allowed_entries_do_not_overflow_symmetrisation():
    s = scalar_system(Q=[[1e150]])  # the largest accepted magnitude: no warning, no inf
    assert s.Q[0, 0, 0] == 1e150
