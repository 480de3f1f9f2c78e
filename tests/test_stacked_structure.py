"""Layout, causality and sparsity of the stacked program (no solver involved)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import random_problem, random_psd
from lqgf_opt import Forecast, LQGSystem, ValidationError
from lqgf_opt.stacked import build_structure, psd_factor
from lqgf_opt.stacked.structure import INIT, NOISE, PORTION, PROBE_N0, PROBE_P, UNFORECAST


@pytest.mark.parametrize("rank", [0, 1, 2, 4])
def test_psd_factor_reconstructs_and_has_the_rank(rank):
    rng = np.random.default_rng(7 + rank)
    M = random_psd(rng, 4, rank) if rank else np.zeros((4, 4))
    G = psd_factor(M)
    assert G.shape == (4, rank)
    # eigh-based factor: exact up to a few ulps of ||M||
    assert_allclose(G @ G.T, M, rtol=0, atol=1e-13 * max(1.0, np.abs(M).max()))


def test_psd_factor_drops_round_off_eigenvalues():
    v = np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)
    M = np.outer(v, v) * 5.0
    M = M + 1e-17 * np.eye(3)  # below SQRT_RTOL * 5
    assert psd_factor(M).shape == (3, 1)


def _small_problem():
    return random_problem(11, n=3, m=2, k=2, T=5, time_varying=True, max_lag=3, portion_rank=2)


@pytest.mark.parametrize("probes", [False, True])
def test_causality_is_the_set_of_structural_zeros(probes):
    prob = _small_problem()
    st = build_structure(prob, probes=probes)
    T, fc = st.T, prob.forecast
    for g in range(st.n_groups):
        kind, ref = int(st.group_kind[g]), int(st.group_ref[g])
        cols = np.arange(st.columns(g).start, st.columns(g).stop)
        if cols.size == 0:
            continue
        if kind == INIT:
            xs, us = 0, 0
        elif kind == UNFORECAST:
            xs, us = ref, ref          # tilde-w_{ref-1} enters x_ref, reaches eta_ref
        elif kind == NOISE:
            xs, us = ref + 1, ref      # v_ref reaches u_ref, then x_{ref+1}
        elif kind in (PORTION, PROBE_N0):
            xs, us = int(fc.tau[ref]) + 1, int(fc.tau[ref])  # u responds once revealed
        else:
            assert kind == PROBE_P
            xs, us = ref, ref
        for t in range(T + 1):
            assert np.all((st.posX[t, cols] >= 0) == (t >= xs)), (kind, ref, t)
        for t in range(T):
            assert np.all((st.posU[t, cols] >= 0) == (t >= us)), (kind, ref, t)


def test_probe_columns_follow_the_primitives():
    prob = _small_problem()
    st = build_structure(prob, probes=True)
    kinds = st.group_kind[st.col_group]
    assert np.all(kinds[: st.n_primitive] <= PORTION)
    assert np.all(kinds[st.n_primitive:] >= PROBE_N0)
    assert st.groups_of("probe_n0").size == prob.forecast.K
    assert st.groups_of("probe_p").size == prob.system.T + 1
    assert build_structure(prob).n_columns == st.n_primitive


def test_slab_views_and_response_indices_agree():
    prob = _small_problem()
    st = build_structure(prob, probes=True)
    z = np.random.default_rng(3).standard_normal(st.nz)
    Phi_x, Phi_u = st.responses(z)
    for t in range(st.T + 1):
        cols = np.nonzero(st.posX[t] >= 0)[0]
        assert np.array_equal(Phi_x[t][:, cols], st.slab(z, "X", t))
        assert np.all(Phi_x[t][:, st.posX[t] < 0] == 0.0)
    for t in range(st.T):
        cols = np.nonzero(st.posU[t] >= 0)[0]
        assert np.array_equal(Phi_u[t][:, cols], st.slab(z, "U", t))
    # every unknown is exactly one slab entry
    seen = np.zeros(st.nz, dtype=int)
    for t in range(st.T + 1):
        seen[st.x_index(t)[st.x_index(t) >= 0]] += 1
        if t < st.T:
            seen[st.u_index(t)[st.u_index(t) >= 0]] += 1
            seen[st.offL[t]: st.offL[t] + st.m * st.n * (t + 1)] += 1
            seen[st.offY[t]: st.offY[t] + st.m * st.k * (t + 1)] += 1
    assert np.all(seen == 1)


def test_equality_rows_are_sparse():
    # the robot at full size: no row couples more than one step's worth of blocks
    from conftest import EXAMPLES
    from lqgf_opt import load_problem

    prob = load_problem(EXAMPLES / "robot.json")
    st = build_structure(prob, probes=True)
    A, b = st.equality()
    n, m, k = st.n, st.m, st.k
    row_nnz = np.diff(A.tocsr().indptr)
    assert row_nnz.max() <= 1 + n + max(n, m, k)
    assert A.nnz < 4 * st.nz
    assert b.shape == (st.neq,)


def test_primitive_columns_names_and_errors():
    prob = _small_problem()
    st = build_structure(prob)
    assert st.primitive_columns("init", 0) == st.columns(0)
    sl = st.primitive_columns("noise", 2)
    assert np.all(st.group_kind[st.col_group[sl]] == NOISE)
    with pytest.raises(ValidationError, match="kind"):
        st.primitive_columns("bogus", 0)
    with pytest.raises(ValidationError, match=r"portion\[999\]"):
        st.primitive_columns("portion", 999)
    with pytest.raises(ValidationError, match="which"):
        st.slab(np.zeros(st.nz), "Z", 0)
    with pytest.raises(ValidationError, match="kind"):
        st.groups_of("nope")


def test_build_structure_argument_errors():
    sysm = LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=3)
    fc = Forecast.preview(1, horizon=3, H=1)
    with pytest.raises(TypeError, match="forecast is required"):
        build_structure(sysm)
    from lqgf_opt import DimensionError, Problem

    with pytest.raises(TypeError, match="no separate forecast"):
        build_structure(Problem(sysm, fc), fc)
    with pytest.raises(DimensionError):
        build_structure(sysm, Forecast.preview(1, horizon=4, H=1))
