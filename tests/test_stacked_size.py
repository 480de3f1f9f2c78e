"""Issue 8.2: the stacked program's size and peak memory are estimated before it is built.

The counts must be exact (unknowns, equalities) or upper bounds (nonzeros);
the memory estimate must bound the peak RSS of a fresh process that builds
and solves the program (C allocations of the solvers included, which
tracemalloc would not see) within a stated factor.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from conftest import EXAMPLES, ROOT, random_problem
from lqgf_opt import ProblemTooLargeError, ValidationError
from lqgf_opt.model.problem import parse_problem
from lqgf_opt.stacked import build_structure, check_size, estimate_size
from lqgf_opt.stacked.size import MEMORY_FRACTION, available_memory, largest_horizon, measure_peak_memory

#: The estimate is an upper bound on measured peak RSS, at most this many times it.
MEMORY_FACTOR = 3.0


def msd(T: int):
    d = json.loads((EXAMPLES / "mass_spring_damper.json").read_text())
    d["horizon"] = T
    return parse_problem(d)


@pytest.mark.parametrize("probes", [False, True])
@pytest.mark.parametrize("case", [
    dict(seed=1, n=3, m=2, k=2, T=7, time_varying=True, max_lag=3, portion_rank=2),
    dict(seed=2, n=2, m=1, k=1, T=5, unforecast_rank=0),
    dict(seed=3, n=4, m=2, k=3, T=6, time_varying=True, V_zero=True),
])
def test_counts_match_the_built_structure(case, probes):
    kw = dict(case)
    prob = random_problem(kw.pop("seed"), **kw)
    est = estimate_size(prob, probes=probes)
    st = build_structure(prob, probes=probes)
    A, _ = st.equality()
    assert est.unknowns == st.nz and est.equalities == st.neq and est.columns == st.n_columns
    assert A.nnz <= est.nnz_A and st.objective().nnz <= est.nnz_P


def test_a_time_invariant_shape_extrapolates_exactly():
    from lqgf_opt.stacked.size import _Shape, _counts

    small = _Shape.of(msd(12))
    for T in (20, 57):
        assert _counts(small.at_horizon(T), True) == _counts(_Shape.of(msd(T)), True)


def test_refusal_names_the_estimate_and_the_largest_horizon():
    prob = msd(60)
    est = estimate_size(prob, probes=True)
    avail = int(est.bytes / MEMORY_FRACTION / 2)   # half of what it needs
    with pytest.raises(ProblemTooLargeError, match=r"T=60: .* unknowns.*largest horizon .* T=\d+") as err:
        check_size(prob, probes=True, available=avail)
    assert isinstance(err.value, ValidationError)  # exit 2 at the CLI
    T_max = err.value.largest_T
    assert 0 < T_max < 60
    budget = int(MEMORY_FRACTION * avail)
    assert estimate_size(msd(T_max), probes=True).bytes <= budget < estimate_size(msd(T_max + 1), probes=True).bytes
    assert largest_horizon(prob, budget, probes=True) == T_max
    assert check_size(prob, probes=True, available=avail, force=True).bytes == est.bytes
    assert available_memory() > 0


def test_verify_refuses_a_horizon_of_2000_quickly(tmp_path):
    d = json.loads((EXAMPLES / "mass_spring_damper.json").read_text())
    d["horizon"] = 2000
    path = tmp_path / "msd2000.json"
    path.write_text(json.dumps(d))
    out = subprocess.run([sys.executable, "-m", "lqgf_opt.cli", "verify", str(path)], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    assert "too large" in out.stderr and "largest horizon" in out.stderr and "Traceback" not in out.stderr
    assert out.stdout == ""


def measure(T: int, layer: str, problem: str = "mass_spring_damper.json") -> tuple[int, int]:
    d = json.loads((EXAMPLES / problem).read_text())
    d["horizon"] = T
    return measure_peak_memory(d, layer, timeout=900)


@pytest.mark.parametrize("layer", ["cvxpy", "casadi"])
def test_estimate_bounds_measured_peak_memory(layer):
    est, rss = measure(25, layer)
    assert rss <= est <= MEMORY_FACTOR * rss, (est / 1e6, rss / 1e6)


@pytest.mark.slow
@pytest.mark.parametrize("layer", ["cvxpy", "casadi"])
@pytest.mark.parametrize("T, problem", [(60, "mass_spring_damper.json"), (100, "mass_spring_damper.json"),
                                        (40, "robot.json")])
def test_estimate_bounds_measured_peak_memory_at_larger_sizes(layer, T, problem):
    est, rss = measure(T, layer, problem)
    assert rss <= est <= MEMORY_FACTOR * rss, (est / 1e6, rss / 1e6)
