"""The stationary (infinite-horizon) solver: published formulas, finite-horizon limit, failures."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import EXAMPLES, random_psd
from lqgf_opt import (
    Forecast, LQGSystem, NotDetectableError, NotStabilizableError, StationaryError,
    UnitCircleModeError, ValidationError, load_problem, solve,
)
from lqgf_opt.closed_form.dare import unreachable_modes
from lqgf_opt.exceptions import ForecastError
from lqgf_opt.simulation.stationary import default_stationary_policies, exact_per_step

INF = "infinite"


def random_stationary(rng, n=4, m=2, k=3, *, V_zero=False, unstable=True):
    A = rng.standard_normal((n, n)) * 0.6
    if unstable:
        A[0, 0] += 0.9
    B = rng.standard_normal((n, m))
    C = rng.standard_normal((k, n))
    V = np.zeros((k, k)) if V_zero else random_psd(rng, k) + 0.05 * np.eye(k)
    sysm = LQGSystem.create(A, B, C, random_psd(rng, n, rank=max(1, n - 1)) + 0.05 * np.eye(n),
                            random_psd(rng, m) + 0.3 * np.eye(m), random_psd(rng, n), V, horizon=INF)
    return sysm, random_psd(rng, n) + 0.05 * np.eye(n)


def yu_per_step(P, A, B, R, W, k):
    """Yu et al. (NeurIPS 2020), k exact predictions: Tr(PW) - sum_{i<k} Tr(P F^i H F^i' P W)."""
    S = R + B.T @ P @ B
    F = A - B @ np.linalg.solve(S, B.T @ P @ A)          # their K = S^{-1} B'PA, u = -K x
    H = B @ np.linalg.solve(S, B.T)
    out, Fi = np.trace(P @ W), np.eye(A.shape[0])
    for _ in range(k):
        out -= np.trace(P @ Fi @ H @ Fi.T @ P @ W)
        Fi = F @ Fi
    return float(out)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("k", [1, 2, 4, 8])
def test_full_state_preview_equals_yu_et_al(seed, k):
    rng = np.random.default_rng(seed)
    n = 4
    base, W = random_stationary(rng, n=n, k=n)
    sysm = LQGSystem.create(base.A, base.B, np.eye(n), base.Q, base.R, None, np.zeros((n, n)), horizon=INF)
    sol = solve(sysm, Forecast.preview(W, horizon=INF, H=k))
    yu = yu_per_step(sol.P, sysm.A, sysm.B, sysm.R, W, k)
    # C = I, V = 0: the state is measured exactly, so the estimation part vanishes
    assert sol.cost.est == pytest.approx(0.0, abs=1e-12 * sol.cost.total)
    assert_allclose(sol.cost.per_step, yu, rtol=1e-10)  # same algebra, different order: round-off
    # the check can fail: the transposed ordering F^i' H F^i is a different number
    F = sol.Acl
    alt = float(np.trace(sol.P @ W) - sum(np.trace(sol.P @ np.linalg.matrix_power(F, i).T @ sol.Lam
                                                   @ np.linalg.matrix_power(F, i) @ sol.P @ W)
                                          for i in range(k)))
    if k > 1:
        assert abs(alt - yu) > 1e-6 * abs(yu)


def test_finite_horizon_middle_average_converges_geometrically():
    """(J(2T) - J(T)) / T -> per_step; the boundary terms cancel, the rest decays like rho(Acl)^(2T)."""
    prob = load_problem(EXAMPLES / "robot_stationary.json")
    sol = solve(prob)
    errs = []
    for T in (10, 20, 40, 80):
        J = [solve(prob.system.with_horizon(h), prob.forecast.finite(h)).cost.total for h in (T, 2 * T)]
        errs.append(abs((J[1] - J[0]) / T - sol.cost.per_step))
    rho = max(sol.control_radius, sol.filter_radius)
    # geometric decay once past the transient: doubling T from T multiplies the error by
    # about rho^(2T) (measured here: 5.1e-4 for T = 20 -> 40 and 4.9e-7 for 40 -> 80,
    # against rho^40 = 9.7e-4 and rho^80 = 9.4e-7 with rho = 0.841)
    assert errs[2] <= 2 * rho ** 40 * errs[1]
    assert errs[3] <= 2 * rho ** 80 * errs[2]
    # T = 80: what is left is round-off of J(160) (about 6e3 * 1e-16 * 160 steps / 80)
    assert errs[3] < 1e-12 * sol.cost.per_step * 160


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_finite_horizon_limit_random_window(seed):
    rng = np.random.default_rng(10 + seed)
    sysm, W = random_stationary(rng)
    fc = Forecast.window(W, horizon=INF, H=3, gamma=0.7, alpha=1.5)
    sol = solve(sysm, fc)
    rho = max(sol.control_radius, sol.filter_radius)
    T = int(np.ceil(np.log(1e-13) / (2 * np.log(rho)))) + 10
    J = [solve(sysm.with_horizon(h), fc.finite(h)).cost for h in (T, 2 * T)]
    for key in ("total", "lqr", "est", "forecast", "classical"):
        mid = (getattr(J[1], key) - getattr(J[0], key)) / T
        # T is chosen so that rho^(2T) < 1e-13: what is left is round-off of sums of ~2T terms
        assert_allclose(mid, getattr(sol.cost, key), rtol=1e-9, atol=1e-9 * sol.cost.total, err_msg=key)


@pytest.mark.parametrize("model", ["window", "preview", "none", "explicit"])
@pytest.mark.parametrize("V_zero", [False, True])
def test_lyapunov_evaluation_equals_per_step(model, V_zero):
    """An independent route: the stationary covariance of the closed loop (Lyapunov) gives the same cost."""
    rng = np.random.default_rng(hash((model, V_zero)) % 2**32)
    n = 3
    sysm, W = random_stationary(rng, n=n, k=n if V_zero else 2, V_zero=V_zero)
    fc = {"window": lambda: Forecast.window(W, horizon=INF, H=3, gamma=0.5, alpha=0.5),
          "preview": lambda: Forecast.preview(W, horizon=INF, H=2),
          "none": lambda: Forecast.none(W, horizon=INF),
          "explicit": lambda: Forecast.explicit(0.3 * W, [(0, 0.2 * W), (4, 0.5 * random_psd(rng, n, rank=1))],
                                                horizon=INF)}[model]()
    if model == "preview" and not V_zero:
        fc = Forecast.explicit(0.1 * W, [(1, 0.9 * W)], horizon=INF)   # keep tilde-W > 0: A has no unit mode here
    sol = solve(sysm, fc)
    for name in default_stationary_policies(sol):
        ex = exact_per_step(sol, name)
        ref = {"optimal": sol.cost.total, "classical": sol.cost.classical}.get(name)
        if ref is not None:
            # two formulas for one number (DARE traces vs Lyapunov covariance): round-off
            assert_allclose(ex.per_step, ref, rtol=1e-9, err_msg=name)
        assert ex.per_step >= sol.cost.total * (1 - 1e-12), name
    # value identity, exactly as in the finite case
    c = sol.cost
    assert_allclose(c.value, c.value_control + c.value_filter, rtol=1e-10, atol=1e-12 * c.total)


def test_n0_ordering_and_feedforward_gains():
    sol = solve(load_problem(EXAMPLES / "robot_stationary.json"))
    gaps = [np.linalg.eigvalsh(sol.P - N)[0] for N in sol.N0]
    assert min(gaps) >= -1e-10 * np.abs(sol.P).max()          # N0 <= P up to round-off
    for a, b in zip(sol.N0[:-1], sol.N0[1:]):                  # earlier (larger lag) is better
        assert np.linalg.eigvalsh(a - b)[0] >= -1e-10 * np.abs(sol.P).max()
    # G_j = S^{-1} B' (Acl')^j P
    for j in range(sol.ff_gain.shape[0]):
        ref = sol.F @ np.linalg.matrix_power(sol.Acl.T, j) @ sol.P
        assert_allclose(sol.ff_gain[j], ref, rtol=1e-10, atol=1e-12)


def test_not_stabilisable():
    sysm = LQGSystem.create(np.diag([1.2, 0.5]), [[0.0], [1.0]], np.eye(2), np.eye(2), 1, None, np.eye(2),
                            horizon=INF)
    with pytest.raises(NotStabilizableError, match=r"not stabilisable.*lambda = 1.2") as exc:
        solve(sysm, Forecast.none(np.eye(2), horizon=INF))
    assert isinstance(exc.value, StationaryError) and isinstance(exc.value, ValueError)


def test_not_detectable():
    sysm = LQGSystem.create(np.diag([1.2, 0.5]), np.eye(2), [[0.0, 1.0]], np.eye(2), np.eye(2), None, 1,
                            horizon=INF)
    with pytest.raises(NotDetectableError, match=r"forecast-aware Kalman filter: \(A, C\) is not detectable"
                                                 r".*lambda = 1.2"):
        solve(sysm, Forecast.window(np.eye(2), horizon=INF, H=2, gamma=0.5, alpha=1.0))


def test_unit_circle_control_mode_unweighted_by_Q():
    sysm = LQGSystem.create(np.diag([1.0, 0.5]), np.eye(2), np.eye(2), np.diag([0.0, 1.0]), np.eye(2), None,
                            np.eye(2), horizon=INF)
    with pytest.raises(UnitCircleModeError, match=r"control Riccati equation.*lambda = 1 .*Q does not weight"):
        solve(sysm, Forecast.none(np.eye(2), horizon=INF))


def test_unit_circle_filter_mode_unexcited():
    """The robot (double integrators) with a perfect forecast: tilde-W = 0 leaves the filter no stationary gain."""
    prob = load_problem(EXAMPLES / "robot_stationary.json")
    with pytest.raises(UnitCircleModeError, match=r"forecast-aware Kalman filter.*unit circle.*tilde-W"):
        solve(prob.system, Forecast.preview(prob.forecast.total, horizon=INF, H=3))
    # with exact full-state measurements the same forecast is fine: Sigma = 0 and L = I
    s = prob.system
    exact = LQGSystem.create(s.A, s.B, np.eye(4), s.Q, s.R, None, np.zeros((4, 4)), horizon=INF)
    sol = solve(exact, Forecast.preview(prob.forecast.total, horizon=INF, H=3))
    assert_allclose(sol.Sigma, 0.0, atol=1e-14)
    assert_allclose(sol.L, np.eye(4), atol=1e-12)
    assert sol.filter_radius < 1e-9


def test_unreachable_modes_with_jordan_block():
    A = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.3]])
    assert unreachable_modes(A, np.array([[0.0], [1.0], [0.0]])).tolist() == pytest.approx([0.3])
    lam = unreachable_modes(A, np.array([[0.0], [0.0], [1.0]]))
    assert sorted(np.abs(lam)) == pytest.approx([1.0, 1.0], abs=1e-7)
    assert unreachable_modes(A, np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])).size == 0
    # a badly scaled but reachable input is still reachable
    assert unreachable_modes(A, 1e-12 * np.array([[0.0], [1.0], [1.0]])).size == 0


def test_stationary_and_finite_objects_do_not_mix():
    prob = load_problem(EXAMPLES / "robot_stationary.json")
    from lqgf_opt.exceptions import DimensionError

    with pytest.raises(DimensionError, match="stationary"):
        solve(prob.system, Forecast.none(np.eye(4), horizon=10))
    with pytest.raises(DimensionError, match="constant"):
        LQGSystem.create([np.eye(2)] * 3, np.eye(2), np.eye(2), np.eye(2), np.eye(2), None, np.eye(2),
                         horizon=INF)
    with pytest.raises(ValidationError, match="QT"):
        LQGSystem.create(1, 1, 1, 1, 1, None, 1, horizon=INF, QT=1)
    with pytest.raises(ForecastError, match="lag 1 is declared twice"):
        Forecast.explicit(1, [(1, 0.5), (1, 0.5)], horizon=INF)


@pytest.mark.parametrize("seed", range(4))
def test_doubling_equals_lapack_qz(seed):
    """The structured doubling (fast path) and LAPACK's QZ method solve the same DARE."""
    from scipy.linalg import solve_discrete_are

    from lqgf_opt.closed_form.dare import sda

    rng = np.random.default_rng(40 + seed)
    n, m = 5, 2
    A = rng.standard_normal((n, n)) * 0.7
    B = rng.standard_normal((n, m))
    Q = random_psd(rng, n, rank=2)
    R = random_psd(rng, m) + 0.1 * np.eye(m)
    ref = solve_discrete_are(A, B, Q, R)
    got = sda(A, B @ np.linalg.solve(R, B.T), Q)
    assert got is not None
    # two algorithms, one fixed point: agreement to the conditioning of the equation
    assert_allclose(got, ref, rtol=1e-8, atol=1e-10 * np.abs(ref).max())


def test_doubling_reports_no_stabilising_solution():
    from lqgf_opt.closed_form.dare import sda

    # a unit-circle mode that Q does not see: doubling settles at a non-stabilising fixed point,
    # which the closed-loop check refuses
    A = np.diag([1.0, 0.5])
    X = sda(A, np.eye(2), np.diag([0.0, 1.0]))
    K = -np.linalg.solve(np.eye(2) + X, X @ A)
    assert np.max(np.abs(np.linalg.eigvals(A + K))) >= 1.0 - 1e-12


def test_verify_refuses_a_stationary_file():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "lqgf_opt.cli", "verify", str(EXAMPLES / "robot_stationary.json")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "finite-horizon program" in out.stderr


def test_unweighted_unstable_mode_is_stabilised():
    """Departure 1 of theory.md §12.2: the stationary solver returns the stabilising solution.

    Q does not see x_1 (unstable, 1.2): the finite optimum lets it grow, so the finite middle
    average is lower than the stationary cost, which pays to keep the loop bounded.
    """
    from scipy.linalg import solve_discrete_are

    sysm = LQGSystem.create(np.diag([1.2, 0.5]), np.eye(2), np.eye(2), np.diag([0.0, 1.0]), np.eye(2),
                            np.eye(2), np.eye(2), horizon=INF)
    fc = Forecast.none(np.eye(2), horizon=INF)
    sol = solve(sysm, fc)
    assert sol.control_radius < 1.0
    # the stabilising DARE solution, as LAPACK's QZ method finds it: round-off
    assert_allclose(sol.P, solve_discrete_are(sysm.A, sysm.B, sysm.Q, sysm.R), rtol=1e-10, atol=1e-12)
    assert sol.P[0, 0] > 0.1                     # it pays for x_1
    T = 100
    J = [solve(sysm.with_horizon(h), fc.finite(h)).cost.total for h in (T, 2 * T)]
    middle = (J[1] - J[0]) / T
    assert middle < sol.cost.per_step - 0.5      # measured: 1.2127 vs 1.7807


@pytest.mark.parametrize("seed", range(3))
def test_exact_scalar_output_with_perfect_preview_gets_a_stabilising_gain(seed):
    """V = 0, tilde-W = 0, one output, unstable A: Sigma = 0, and the gain on the exact output
    must still stabilise A(I - LC) (the minimum-norm gain is 0 and would leave A itself)."""
    rng = np.random.default_rng(60 + seed)
    n = 3
    A = rng.standard_normal((n, n)) * 0.8
    A[0, 0] += 1.0
    sysm = LQGSystem.create(A, rng.standard_normal((n, 1)), rng.standard_normal((1, n)), np.eye(n), 1.0,
                            None, 0.0, horizon=INF)
    sol = solve(sysm, Forecast.preview(random_psd(rng, n) + 0.1 * np.eye(n), horizon=INF, H=2))
    assert sol.filter_radius < 1.0
    assert_allclose(sol.Sigma, 0.0, atol=1e-10 * np.abs(sol.P).max())
    # the Lyapunov route uses this gain: it must reproduce the per-step cost (round-off)
    assert_allclose(exact_per_step(sol).per_step, sol.cost.per_step, rtol=1e-8)
