"""``lqgf simulate`` and ``lqgf evaluate``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from numpy.testing import assert_allclose

from lqgf_opt import load_problem, solve
from lqgf_opt.cli import main
from lqgf_opt.simulation.evaluation import evaluate_policies
from lqgf_opt.simulation.policies import default_policy_names

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
SCALAR = str(EXAMPLES / "scalar_R1.json")
ROBOT = str(EXAMPLES / "robot.json")


def run_json(capsys, *argv):
    assert main(list(argv)) == 0
    out = capsys.readouterr().out
    return json.loads(out)


def test_simulate_json(capsys):
    out = run_json(capsys, "simulate", SCALAR, "--samples", "4000", "--seed", "3", "--json")
    for key in ("policy", "samples", "seed", "mean", "stderr", "ci95", "per_step", "chunk", "workers",
                "elapsed_s", "exact", "optimal", "z"):
        assert key in out, key
    assert out["policy"] == "optimal" and out["samples"] == 4000 and out["seed"] == 3
    lo, hi = out["ci95"]
    assert lo < out["mean"] < hi
    J = solve(load_problem(SCALAR)).cost.total
    assert_allclose(out["exact"], J, rtol=1e-10, atol=0)  # exact evaluator vs closed form
    assert abs(out["mean"] - J) <= 4 * out["stderr"]
    assert len(out["per_step"]) == 21


def test_simulate_is_reproducible_and_chunk_invariant(capsys):
    a = run_json(capsys, "simulate", SCALAR, "--samples", "1500", "--seed", "5", "--json")
    b = run_json(capsys, "simulate", SCALAR, "--samples", "1500", "--seed", "5", "--json", "--chunk", "512")
    c = run_json(capsys, "simulate", SCALAR, "--samples", "1500", "--seed", "6", "--json")
    for key in ("mean", "stderr", "ci95", "per_step"):
        assert a[key] == b[key], key
    assert a["mean"] != c["mean"]


def test_simulate_policies_and_record(capsys):
    out = run_json(capsys, "simulate", ROBOT, "--samples", "600", "--seed", "1", "--policy", "earliest",
                   "--record", "2", "--json")
    assert out["policy"] == "earliest" and out["anticipative"] is True
    assert len(out["trajectories"]["x"]) == 2 and len(out["trajectories"]["u"][0]) == 50
    gen = run_json(capsys, "simulate", ROBOT, "--samples", "600", "--seed", "1", "--policy", "earliest",
                   "--generic", "--json")
    assert gen["path"] == "generic"
    assert_allclose(gen["mean"], out["mean"], rtol=1e-11, atol=0)  # the two paths differ by round-off


def test_simulate_text(capsys):
    assert main(["simulate", SCALAR, "--samples", "500", "--seed", "2", "--policy", "classical"]) == 0
    text = capsys.readouterr().out
    assert "policy classical" in text and "mean cost" in text and "exact expected cost" in text
    assert "95% CI" in text


@pytest.mark.parametrize("argv, message", [
    (["--samples", "0"], "samples: must be at least 1, found 0"),
    (["--samples", "-5"], "samples: must be at least 1"),
    (["--policy", "bogus"], "unknown policy name 'bogus'"),
    (["--policy", "truncated-0"], "must be at least 1"),
    (["--seed", "-1"], "seed: must be at least 0"),
    (["--workers", "0"], "workers: must be at least 1"),
])
def test_simulate_errors(capsys, argv, message):
    assert main(["simulate", SCALAR, *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lqgf: error: ") and message in err
    assert "Traceback" not in err


def test_simulate_missing_file(capsys, tmp_path):
    assert main(["simulate", str(tmp_path / "nope.json")]) == 2
    assert "cannot read file" in capsys.readouterr().err


def test_evaluate_json_default(capsys):
    out = run_json(capsys, "evaluate", ROBOT, "--json")
    prob = load_problem(ROBOT)
    assert list(out) == default_policy_names(prob.forecast)
    ref = evaluate_policies(prob)
    for name, cost in out.items():
        assert cost == ref[name].total
    sol = solve(prob)
    assert_allclose(out["optimal"], sol.cost.total, rtol=1e-10, atol=0)   # exact vs closed form
    assert_allclose(out["classical"], sol.cost.classical, rtol=1e-10, atol=0)


def test_evaluate_selected(capsys):
    out = run_json(capsys, "evaluate", SCALAR, "--policy", "classical", "truncated-3", "--policy", "earliest",
                   "--json")
    assert list(out) == ["classical", "truncated-3", "earliest"]
    assert out["earliest"] < out["truncated-3"] < out["classical"]


def test_evaluate_text(capsys):
    assert main(["evaluate", ROBOT]) == 0
    text = capsys.readouterr().out
    assert "truncated-5" in text and "clairvoyant" in text and "J* =" in text
    assert "value of the forecast" in text and "lookahead step 5" in text


def test_evaluate_errors(capsys):
    assert main(["evaluate", ROBOT, "--policy", "nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown policy name 'nope'" in err and "Traceback" not in err


def test_simulate_workers_auto_is_the_default_and_changes_no_bit(capsys):
    from lqgf_opt.simulation.montecarlo import available_cores

    # 4 blocks, chunk 1 block: enough chunks for every worker count tried
    base = ["simulate", ROBOT, "--samples", "2000", "--seed", "9", "--chunk", "512", "--json"]
    default = run_json(capsys, *base)
    auto = run_json(capsys, *base, "--workers", "auto")
    one = run_json(capsys, *base, "--workers", "1")
    assert default["workers"] == auto["workers"] == min(available_cores(), 4)
    assert one["workers"] == 1
    for key in ("mean", "stderr", "ci95", "std", "per_step", "per_step_stderr"):
        assert default[key] == one[key] == auto[key], key


def test_simulate_workers_must_be_a_count_or_auto(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", SCALAR, "--workers", "many"])
    assert exc.value.code == 2
    assert "expected a positive integer or 'auto', found 'many'" in capsys.readouterr().err


def test_evaluate_no_progress_flag(capsys):
    out = run_json(capsys, "evaluate", SCALAR, "--no-progress", "--json")
    assert "optimal" in out
    assert capsys.readouterr().err == ""
