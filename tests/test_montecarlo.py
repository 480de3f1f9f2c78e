"""Monte Carlo engine (lqgf_opt.simulation.montecarlo): agreement with J*, determinism, the two paths."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.special import ndtri

from lqgf_opt import (
    DimensionError,
    Forecast,
    LQGSystem,
    OnlineController,
    Problem,
    ValidationError,
    load_problem,
    solve,
)
from lqgf_opt.simulation.evaluation import evaluate_linear, exact_cost
from lqgf_opt.simulation.montecarlo import BLOCK, psd_factors, simulate
from lqgf_opt.simulation.policies import LinearPolicy, default_policy_names

from conftest import random_case as random_problem

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

#: |mean - exact| <= N_SE standard errors for a single comparison (two-sided false-alarm
#: probability 6e-5 for a correct engine; the seeds are fixed, so the outcome is too).
N_SE = 4.0


def family_z(count: int, alpha: float = 1e-4) -> float:
    """Bonferroni threshold: family-wise false-alarm probability alpha over ``count`` z-tests."""
    return float(-ndtri(alpha / (2 * count)))


def example(name):
    return load_problem(EXAMPLES / name)


def window_gamma1():
    sysm = random_problem(21, time_varying=False).system
    return Problem(sysm, Forecast.window(np.eye(3), horizon=sysm.T, H=3, gamma=1.0, alpha=2.0))


def preview_problem():
    sysm = random_problem(22).system
    return Problem(sysm, Forecast.preview(np.diag([1.0, 0.5, 0.0]), horizon=sysm.T, H=2))


def varying_ranks():
    """Ranks of V_t, tilde-W_t and the portions change with t (zero at some steps); X has rank 1."""
    base = random_problem(23)
    s0, f0 = base.system, base.forecast
    T, n, k = s0.T, s0.n, s0.k
    rng = np.random.default_rng(23)

    def psd(rank, size):
        G = rng.normal(size=(size, rank))
        return G @ G.T

    V = [psd(t % (k + 1), k) for t in range(T + 1)]
    X = psd(1, n)
    sysm = LQGSystem.create(list(s0.A), list(s0.B), list(s0.C), list(s0.Q[:T]), list(s0.R), X, V,
                            horizon=T, QT=s0.QT)
    Wt = [psd((t + 1) % (n + 1), n) for t in range(T)]
    portions = [(int(t), int(tau), psd(int(j % (n + 1)), n)) for j, (t, tau) in enumerate(zip(f0.t, f0.tau))]
    return Problem(sysm, Forecast.explicit(Wt, portions, horizon=T))


CASES = {
    "robot": (lambda: example("robot.json"), 20000),
    "scalar_R1": (lambda: example("scalar_R1.json"), 20000),
    "scalar_R100": (lambda: example("scalar_R100.json"), 20000),
    "random_tv": (lambda: random_problem(1), 20000),
    "random_ti": (lambda: random_problem(2, time_varying=False), 20000),
    "V_zero": (lambda: random_problem(3, V_zero=True), 20000),
    "tW_zero": (lambda: random_problem(4, tW_zero=True), 20000),
    "rank_deficient": (lambda: random_problem(5, rank_def=True, singular_Q=True), 20000),
    "window_gamma1": (window_gamma1, 20000),
    "preview_singular_W": (preview_problem, 20000),
    "varying_ranks": (varying_ranks, 20000),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_optimal_lands_on_Jstar(name):
    make, N = CASES[name]
    prob = make()
    sol = solve(prob)
    res = simulate(sol, "optimal", samples=N, seed=1000 + sorted(CASES).index(name))
    J = sol.cost.total
    assert res.samples == N and res.path == "fast"
    # the test has power: the standard error is a small fraction of J*
    assert res.stderr < 0.02 * J
    assert abs(res.mean - J) <= N_SE * res.stderr, (res.mean, J, res.stderr)
    assert res.ci95[0] < res.mean < res.ci95[1]


@pytest.mark.parametrize("name", ["robot", "random_tv", "rank_deficient", "varying_ranks"])
def test_every_policy_lands_on_its_exact_cost(name):
    make, _ = CASES[name]
    prob = make()
    sol = solve(prob)
    names = default_policy_names(prob.forecast)
    z = family_z(len(names))
    for i, pol in enumerate(names):
        res = simulate(sol, pol, samples=10000, seed=77 + i)
        exact = exact_cost(sol, pol).total
        assert abs(res.mean - exact) <= z * res.stderr, (pol, res.mean, exact, res.stderr)
        assert res.anticipative == (pol == "earliest" and bool(np.any(prob.forecast.tau > 0)))


def test_per_step_profile_matches_exact():
    prob = example("robot.json")
    sol = solve(prob)
    res = simulate(sol, "optimal", samples=20000, seed=5)
    ex = exact_cost(sol, "optimal").per_step
    z = family_z(ex.size)
    assert np.all(np.abs(res.per_step - ex) <= z * res.per_step_stderr)
    assert_allclose(res.per_step.sum(), res.mean, rtol=1e-12, atol=0)  # same samples, summed differently


def test_the_check_can_fail():
    """A wrong target is rejected: classical's cost, or J* shifted by 6 standard errors."""
    prob = example("robot.json")
    sol = solve(prob)
    res = simulate(sol, "optimal", samples=20000, seed=9)
    assert res.agrees_with(sol.cost.total)
    assert not res.agrees_with(sol.cost.classical)
    assert not res.agrees_with(sol.cost.total + 6 * res.stderr)
    cl = simulate(sol, "classical", samples=20000, seed=9)
    assert not cl.agrees_with(sol.cost.total)
    assert abs(res.z_score(sol.cost.total)) <= N_SE


@pytest.mark.slow
def test_robot_million_trajectories_two_workers():
    """High-power check: 10^6 trajectories resolve J* to about 0.03 % (one standard error)."""
    prob = example("robot.json")
    sol = solve(prob)
    res = simulate(sol, "optimal", samples=1_000_000, seed=2024, workers=2)
    assert res.stderr < 4e-4 * sol.cost.total
    assert abs(res.mean - sol.cost.total) <= N_SE * res.stderr


@pytest.mark.slow
@pytest.mark.parametrize("name", ["robot", "scalar_R100", "rank_deficient"])
def test_every_policy_high_power(name):
    prob = CASES[name][0]()
    sol = solve(prob)
    names = default_policy_names(prob.forecast)
    z = family_z(len(names))
    for i, pol in enumerate(names):
        res = simulate(sol, pol, samples=200_000, seed=500 + i, workers=2)
        exact = exact_cost(sol, pol).total
        assert abs(res.mean - exact) <= z * res.stderr, (pol, res.mean, exact, res.stderr)


# ---------------------------------------------------------------------- determinism
def test_same_seed_same_bits_whatever_the_chunk():
    prob = random_problem(31)
    sol = solve(prob)
    runs = [simulate(sol, "optimal", samples=2000, seed=4, chunk=c) for c in (1, 512, 1536, None)]
    gen = [simulate(sol, "optimal", samples=2000, seed=4, chunk=c, fast=False) for c in (512, 2048)]
    for r in runs[1:]:
        assert r.mean == runs[0].mean and r.stderr == runs[0].stderr
        assert np.array_equal(r.per_step, runs[0].per_step)
        assert np.array_equal(r.per_step_stderr, runs[0].per_step_stderr)
    assert gen[0].mean == gen[1].mean and np.array_equal(gen[0].per_step, gen[1].per_step)
    assert runs[0].chunk == BLOCK and runs[2].chunk == 3 * BLOCK


@pytest.mark.parametrize("method", [None, "spawn"])
def test_same_seed_same_bits_whatever_the_workers(method):
    prob = example("robot.json")
    sol = solve(prob)
    one = simulate(sol, "truncated-2", samples=5 * BLOCK - 7, seed=12, chunk=BLOCK)
    two = simulate(sol, "truncated-2", samples=5 * BLOCK - 7, seed=12, chunk=BLOCK, workers=2,
                   start_method=method)
    assert two.workers == 2 and one.workers == 1
    assert one.mean == two.mean and one.stderr == two.stderr
    assert np.array_equal(one.per_step, two.per_step)


def test_generic_policy_in_workers():
    prob = random_problem(44)
    one = simulate(prob, ZeroInput(prob.system.m), samples=3 * BLOCK, seed=1, chunk=BLOCK)
    two = simulate(prob, ZeroInput(prob.system.m), samples=3 * BLOCK, seed=1, chunk=BLOCK, workers=2,
                   start_method="spawn")
    assert two.workers == 2 and one.mean == two.mean
    import multiprocessing

    if "fork" in multiprocessing.get_all_start_methods():
        class Local(ZeroInput):      # not picklable: fine when the workers are forked
            pass

        three = simulate(prob, Local(prob.system.m), samples=3 * BLOCK, seed=1, chunk=BLOCK, workers=2,
                         start_method="fork")
        assert three.mean == one.mean


def test_other_seed_other_numbers_and_prefix_stability():
    sol = solve(random_problem(32))
    a = simulate(sol, samples=10, seed=1, record=4)
    b = simulate(sol, samples=700, seed=1, record=4)
    c = simulate(sol, samples=10, seed=2, record=4)
    # the first trajectories depend on (seed, block) only, not on N
    assert np.array_equal(a.trajectories.x, b.trajectories.x)
    assert not np.array_equal(a.trajectories.x, c.trajectories.x)
    assert a.mean != c.mean


def test_seed_none_is_reported_and_reproducible():
    sol = solve(random_problem(33))
    a = simulate(sol, samples=100, seed=None)
    b = simulate(sol, samples=100, seed=a.seed)
    assert a.mean == b.mean


def test_common_random_numbers_across_policies():
    prob = random_problem(34)
    sol = solve(prob)
    sysm = prob.system
    recs = {p: simulate(sol, p, samples=50, seed=3, record=5).trajectories
            for p in ("optimal", "classical", "truncated-1", "earliest")}

    def disturbances(tr):
        x, u = tr.x, tr.u
        return np.stack([x[:, t + 1] - x[:, t] @ sysm.A[t].T - u[:, t] @ sysm.B[t].T for t in range(sysm.T)], 1)

    ref = recs["optimal"]
    w_ref = disturbances(ref)
    for p, tr in recs.items():
        assert np.array_equal(tr.x[:, 0], ref.x[:, 0]), p
        # w_t recovered from the recorded loop; only round-off of the recovery differs
        assert_allclose(disturbances(tr), w_ref, rtol=0, atol=1e-10 * np.abs(w_ref).max())


# ---------------------------------------------------------------------- fast vs generic
@pytest.mark.parametrize("prob_name", ["random_tv", "rank_deficient", "varying_ranks", "robot"])
def test_fast_path_equals_generic_loop(prob_name):
    prob = CASES[prob_name][0]()
    sol = solve(prob)
    for pol in default_policy_names(prob.forecast):
        f = simulate(sol, pol, samples=600, seed=8, record=6)
        g = simulate(sol, pol, samples=600, seed=8, record=6, fast=False)
        assert (f.path, g.path) == ("fast", "generic")
        tf, tg = f.trajectories, g.trajectories
        scale = np.abs(tg.u).max()
        # the fast path applies the same linear maps, factored differently: round-off only
        assert_allclose(tf.u, tg.u, rtol=0, atol=1e-11 * scale, err_msg=pol)
        assert_allclose(tf.x_hat, tg.x_hat, rtol=0, atol=1e-11 * np.abs(tg.x_hat).max(), err_msg=pol)
        assert_allclose(tf.x, tg.x, rtol=0, atol=1e-11 * np.abs(tg.x).max(), err_msg=pol)
        assert_allclose(f.mean, g.mean, rtol=1e-11, atol=0, err_msg=pol)


def test_user_linear_policy_runs_on_both_paths():
    prob = random_problem(35)
    sol = solve(prob)
    sysm = prob.system
    # a deliberately mistuned law: optimal gains at 70 %, a delayed schedule
    lp = LinearPolicy.create(sysm, prob.forecast, L=sol.L, K=0.7 * sol.K,
                             feedforward=[(int(t), int(i), G) for t, i, G in zip(sol.ff_t, sol.ff_i, sol.ff_gain)],
                             schedule=np.asarray(prob.forecast.t), name="mistuned")
    f = simulate(sol, lp, samples=20000, seed=2)
    g = simulate(sol, lp, samples=1000, seed=2, fast=False)
    h = simulate(sol, lp, samples=1000, seed=2)
    assert f.policy == "mistuned"
    assert_allclose(g.mean, h.mean, rtol=1e-11, atol=0)  # round-off only (see above)
    exact = evaluate_linear(lp).total
    assert exact > sol.cost.total
    assert abs(f.mean - exact) <= N_SE * f.stderr


class ZeroInput:
    """A user-supplied policy: u = 0."""

    name = "zero-input"

    def __init__(self, m):
        self.m = m

    def reset(self, batch=None):
        self.batch = batch

    def step(self, y, revealed=None):
        return np.zeros((self.batch, self.m))


def test_user_policy_object():
    prob = random_problem(36)
    sysm = prob.system
    res = simulate(prob, ZeroInput(sysm.m), samples=20000, seed=6)
    assert res.path == "generic" and res.policy == "zero-input"
    assert res.trajectories is None
    zero = LinearPolicy.create(sysm, prob.forecast, L=np.zeros((sysm.T, sysm.n, sysm.k)),
                               K=np.zeros((sysm.T, sysm.m, sysm.n)))
    exact = evaluate_linear(zero).total
    assert abs(res.mean - exact) <= N_SE * res.stderr
    rec = simulate(prob, ZeroInput(sysm.m), samples=10, seed=6, record=2)
    assert rec.trajectories.x_hat is None and np.all(rec.trajectories.u == 0)


class Spy:
    """Records what a policy is handed (for the first trajectory) and returns u = 0."""

    def __init__(self, m):
        self.m = m
        self.keys = []
        self.values = []

    def reset(self, batch=None):
        self.batch = batch

    def step(self, y, revealed=None):
        self.keys.append(sorted(revealed))
        self.values.append({i: np.array(v[0]) for i, v in revealed.items()})
        return np.zeros((self.batch, self.m))


def test_policy_is_handed_exactly_the_revealed_portions():
    prob = random_problem(37)
    fc, sysm = prob.forecast, prob.system
    spy = Spy(sysm.m)
    simulate(prob, spy, samples=1, seed=0)
    for t in range(sysm.T):
        assert spy.keys[t] == sorted(int(i) for i in fc.t[fc.tau == t]), t


def test_revealed_portions_add_up_to_the_disturbance():
    """With tilde-W = 0 the portions handed in are the whole of w_t, as the loop applied it."""
    prob = preview_problem()
    sysm = prob.system
    spy = Spy(sysm.m)
    res = simulate(prob, spy, samples=1, seed=3, record=1)
    x, u = res.trajectories.x[0], res.trajectories.u[0]
    seen = {}
    for vals in spy.values:
        for i, v in vals.items():
            seen[i] = seen.get(i, 0) + v
    for t in range(sysm.T):
        w = x[t + 1] - sysm.A[t] @ x[t] - sysm.B[t] @ u[t]
        assert_allclose(seen[t], w, rtol=0, atol=1e-12 * max(1.0, np.abs(x).max()))  # recovery round-off


def test_portions_are_sampled_with_their_covariance():
    """Sample covariance of one revealed portion against its declared covariance."""
    prob = random_problem(38, rank_def=True)
    fc = prob.forecast
    j = int(np.argmax(fc.t - fc.tau))              # a portion revealed ahead of time
    i, tau, cov = int(fc.t[j]), int(fc.tau[j]), fc.cov[j]

    class Collect(ZeroInput):
        def step(self, y, revealed=None):
            if self.t == tau:
                self.got = np.array(revealed[i])
            self.t += 1
            return super().step(y, revealed)

        def reset(self, batch=None):
            super().reset(batch)
            self.t = 0

    col = Collect(prob.system.m)
    N = 8 * BLOCK
    simulate(prob, col, samples=N, seed=4, chunk=N)
    S = col.got.T @ col.got / N
    se = np.sqrt((cov ** 2 + np.outer(np.diag(cov), np.diag(cov))) / N)  # sd of a Gaussian sample covariance
    z = family_z(cov.size)
    assert np.all(np.abs(S - cov) <= z * se + 1e-12)


# ---------------------------------------------------------------------- statistics
def test_single_sample_and_student_t_interval():
    from scipy.stats import t as student_t

    sol = solve(random_problem(39))
    one = simulate(sol, samples=1, seed=0)
    assert math.isnan(one.stderr) and not one.agrees_with(one.mean)
    js = one.to_json()
    assert js["stderr"] is None and js["ci95"] == [None, None]
    five = simulate(sol, samples=5, seed=0)
    half = 0.5 * (five.ci95[1] - five.ci95[0])
    assert_allclose(half, student_t.ppf(0.975, 4) * five.stderr, rtol=1e-12, atol=0)  # two quantile codes
    assert_allclose(five.stderr, five.std / math.sqrt(5), rtol=1e-15, atol=0)


def test_mean_and_stderr_are_the_sample_statistics():
    """The block-wise reduction equals the plain two-pass statistics of the trajectory costs."""
    prob = random_problem(40)
    sysm = prob.system
    N = 1300
    res = simulate(prob, "optimal", samples=N, seed=1, record=N)
    tr = res.trajectories
    Qx = np.einsum("rti,tij,rtj->rt", tr.x[:, :-1], sysm.Q[:-1], tr.x[:, :-1])
    Ru = np.einsum("rti,tij,rtj->rt", tr.u, sysm.R, tr.u)
    J = Qx.sum(1) + Ru.sum(1) + np.einsum("ri,ij,rj->r", tr.x[:, -1], sysm.Q[-1], tr.x[:, -1])
    # the same costs, computed from the recorded trajectories in another order
    assert_allclose(res.mean, J.mean(), rtol=1e-12, atol=0)
    assert_allclose(res.std, J.std(ddof=1), rtol=1e-9, atol=0)


def test_psd_factors():
    rng = np.random.default_rng(0)
    G = rng.normal(size=(4, 2))
    M = np.stack([G @ G.T, np.zeros((4, 4)), np.eye(4)])
    F = psd_factors(M)
    assert [f.shape[1] for f in F] == [2, 0, 4]
    for f, m in zip(F, M):
        assert_allclose(f @ f.T, m, rtol=0, atol=1e-13 * max(1.0, np.abs(m).max()))  # eigh round-off


# ---------------------------------------------------------------------- progress
def test_progress_bar_only_when_asked_or_on_a_terminal(capsys):
    sol = solve(random_problem(41))
    simulate(sol, samples=100, seed=0)
    assert capsys.readouterr().err == ""
    simulate(sol, samples=100, seed=0, progress=True)
    assert "simulate optimal" in capsys.readouterr().err
    simulate(sol, samples=100, seed=0, progress=False)
    assert capsys.readouterr().err == ""


# ---------------------------------------------------------------------- bad arguments
class WrongShape(ZeroInput):
    """Returns one input too many at step 2."""

    def reset(self, batch=None):
        super().reset(batch)
        self.t = 0

    def step(self, y, revealed=None):
        t, self.t = self.t, self.t + 1
        return np.zeros((self.batch, self.m + (t == 2)))


def test_bad_arguments():
    prob = random_problem(42)
    m = prob.system.m
    for bad in (0, -3):
        with pytest.raises(ValidationError, match=f"samples: must be at least 1, found {bad}"):
            simulate(prob, samples=bad)
    for bad in (2.5, True, "10"):
        with pytest.raises(ValidationError, match="samples: expected an integer"):
            simulate(prob, samples=bad)
    with pytest.raises(ValidationError, match="seed: must be at least 0"):
        simulate(prob, samples=10, seed=-1)
    with pytest.raises(ValidationError, match="workers: must be at least 1"):
        simulate(prob, samples=10, workers=0)
    with pytest.raises(ValidationError, match="chunk: must be at least 1"):
        simulate(prob, samples=10, chunk=0)
    with pytest.raises(ValidationError, match="record: cannot exceed samples"):
        simulate(prob, samples=10, record=11)
    with pytest.raises(ValidationError, match="unknown policy name 'optimum'"):
        simulate(prob, "optimum", samples=10)
    with pytest.raises(ValidationError, match="truncated-<h> must be at least 1"):
        simulate(prob, "truncated-0", samples=10)
    with pytest.raises(ValidationError, match="reset\\(batch\\) and step"):
        simulate(prob, object(), samples=10)
    with pytest.raises(DimensionError, match=rf"step 2 returned u of shape \({BLOCK}, {m + 1}\); "
                                             rf"expected \({BLOCK}, {m}\)"):
        simulate(prob, WrongShape(m), samples=10)

    class NaNInput(ZeroInput):
        def step(self, y, revealed=None):
            return np.full((self.batch, self.m), np.nan)

    with pytest.raises(ValidationError, match="step 0 returned u with NaN"):
        simulate(prob, NaNInput(m), samples=10)

    class BadSchedule(ZeroInput):
        def reveal_schedule(self, forecast):
            return np.asarray(forecast.t) + 1

    with pytest.raises(ValidationError, match=r"reveal_schedule\[0\]: .* needs 0 <= step <= t=0"):
        simulate(prob, BadSchedule(m), samples=10)

    class Local(ZeroInput):
        pass

    with pytest.raises(ValidationError, match="cannot be sent to worker processes"):
        simulate(prob, Local(m), samples=4 * BLOCK, chunk=BLOCK, workers=2, start_method="spawn")
    with pytest.raises(ValidationError, match="start_method: must be one of"):
        simulate(prob, samples=4 * BLOCK, chunk=BLOCK, workers=2, start_method="teleport")
    with pytest.raises(ValidationError, match="source"):
        simulate("robot.json", samples=10)
    other = random_problem(43, n=2, m=1, k=1)
    with pytest.raises(DimensionError, match="built for"):
        simulate(prob, LinearPolicy.create(other.system, other.forecast, L=np.zeros((8, 2, 1)),
                                           K=np.zeros((8, 1, 2))), samples=10)
    # a built-in controller of another system is caught by its own shape checks
    with pytest.raises(DimensionError):
        simulate(prob, OnlineController(solve(other)), samples=10)
