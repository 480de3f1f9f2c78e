"""Sweep specs: grid product, explicit points, seeds, dotted paths, validation."""

from __future__ import annotations

import json

import pytest

from lqgf_opt import ProblemFileError, ValidationError, parse_problem
from lqgf_opt.sweep.spec import apply_overrides, column_kind, load_spec, parse_spec, problem_hash

from conftest import EXAMPLES


def spec_of(**kw):
    return parse_spec({"problem": "robot.json", **kw}, base_dir=EXAMPLES, source="spec.toml")


def test_grid_is_the_full_product_last_key_fastest():
    spec = spec_of(grid={"forecast.gamma": [0.0, 0.5, 1.0], "forecast.H": [1, 3]})
    assert spec.n_points == 6
    pts = [dict(spec.point(i)[0]) for i in range(6)]
    assert pts[0] == {"forecast.gamma": 0.0, "forecast.H": 1}
    assert pts[1] == {"forecast.gamma": 0.0, "forecast.H": 3}
    assert pts[5] == {"forecast.gamma": 1.0, "forecast.H": 3}
    assert len({json.dumps(p, sort_keys=True) for p in pts}) == 6
    assert spec.problem(5)["forecast"]["gamma"] == 1.0 and spec.problem(5)["forecast"]["H"] == 3
    with pytest.raises(IndexError):
        spec.point(6)


def test_points_times_grid_times_seeds():
    spec = spec_of(compute=["simulate"], grid={"forecast.H": [1, 2]},
                   points=[{"system.R*": 0.5}, {"system.R*": 2.0, "forecast.alpha": 3.0}], seeds=[7, 9])
    assert spec.n_points == 2 * 2 * 2
    over, seed = spec.point(3)
    assert dict(over) == {"forecast.H": 1, "system.R*": 2.0, "forecast.alpha": 3.0} and seed == 9
    assert spec.problem(3)["system"]["R"] == [[2.0, 0.0], [0.0, 2.0]]
    assert spec.seeds == (7, 9)
    assert spec_of(compute=["simulate"], seeds=3).seeds == (0, 1, 2)


def test_only_points():
    spec = spec_of(points=[{"forecast.H": 2}, {"forecast.H": 4}])
    assert spec.n_points == 2 and spec.problem(1)["forecast"]["H"] == 4


def test_list_indices_and_scaling():
    base = {"system": {"A": [[1, 2], [3, 4]]}, "constraints": [{"risk": 0.1}, {"risk": 0.2}]}
    out = apply_overrides(base, [("constraints.1.risk", 0.05), ("system.A.0.1", 9), ("system.A*", 2)])
    assert out["constraints"] == [{"risk": 0.1}, {"risk": 0.05}]
    assert out["system"]["A"] == [[2.0, 18.0], [6.0, 8.0]]
    assert base["constraints"][1]["risk"] == 0.2 and base["system"]["A"][0][1] == 2  # base untouched
    with pytest.raises(ValidationError, match=r"constraints\.5\.risk: index 5 out of range"):
        apply_overrides(base, [("constraints.5.risk", 0.1)])
    with pytest.raises(ValidationError, match="expected an integer"):
        apply_overrides(base, [("constraints.first.risk", 0.1)])
    with pytest.raises(ValidationError, match="'system.B' is not in the base problem"):
        apply_overrides(base, [("system.B.0", 1)])


def test_hash_is_canonical():
    a = {"forecast": {"H": 1, "gamma": 0.5}, "horizon": 3}
    b = {"horizon": 3, "forecast": {"gamma": 0.5, "H": 1}}
    assert problem_hash(a) == problem_hash(b)
    assert problem_hash(a) != problem_hash({**a, "horizon": 4})
    # the JSON and the TOML robot files are the same problem up to name and description
    js = json.loads((EXAMPLES / "robot.json").read_text())
    import tomllib

    tm = tomllib.loads((EXAMPLES / "robot.toml").read_text())
    for d in (js, tm):
        d.pop("description", None)
    assert parse_problem(js).to_dict() == parse_problem(tm).to_dict()
    assert problem_hash(parse_problem(js).to_dict()) == problem_hash(parse_problem(tm).to_dict())


def test_column_kinds():
    assert column_kind([1, 2]) == "int"
    assert column_kind([1, 2.5]) == "float"
    assert column_kind([True, False]) == "bool"
    assert column_kind(["a"]) == "str"
    assert column_kind([[[1]], 2]) == "json"
    spec = spec_of(grid={"forecast.H": [1, 2], "forecast.alpha": [1, 2.5]})
    assert dict(spec.columns) == {"forecast.H": "int", "forecast.alpha": "float"}


@pytest.mark.parametrize("data, match", [
    ({"grid": {"forecast.nope.x": [1]}}, r"'forecast.nope' is not in the base problem"),
    ({"grid": {"forecast.H": []}}, r"non-empty list"),
    ({"grid": {"forecast.H": 3}}, r"non-empty list"),
    ({"compute": ["solve", "fly"]}, r"compute:"),
    ({"seeds": [1, 2]}, r"seeds: only simulate"),
    ({"compute": ["simulate"], "seeds": [1, 1]}, r"seeds:"),
    ({"simulate": {"samples": 1}}, r"simulate.samples"),
    ({"simulate": {"workers": 2}}, r"simulate: unknown option"),
    ({"verify": {"backend": "gurobi"}}, r"verify.backend"),
    ({"points": [{"forecast.H": 2}], "grid": {"forecast.H": [1]}}, r"also a grid key"),
    ({"points": [{}]}, r"points\[0\]: empty"),
    ({"gird": {}}, r"unknown key\(s\) \['gird'\]"),
    ({"grid": {"forecast..H": [1]}}, r"empty path segment"),
])
def test_bad_specs_name_the_field(data, match):
    with pytest.raises(ProblemFileError if "not in the base" not in match else ValidationError, match=match):
        spec_of(**data)


def test_missing_base_and_too_many_points(tmp_path):
    with pytest.raises(ProblemFileError, match="does not exist"):
        parse_spec({"problem": "nope.json"}, base_dir=tmp_path)
    with pytest.raises(ValidationError, match="at most 10,000,000 fit"):
        spec_of(grid={f"system.A.{i}.{j}": list(range(10)) for i in range(2) for j in range(4)})


def test_spec_path_is_relative_to_the_spec_file(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "base.json").write_text((EXAMPLES / "scalar_R1.json").read_text())
    (tmp_path / "s.toml").write_text('problem = "sub/base.json"\n[grid]\n"forecast.gamma" = [0.0, 1.0]\n')
    spec = load_spec(tmp_path / "s.toml")
    assert spec.problem_path == (tmp_path / "sub" / "base.json").resolve() and spec.n_points == 2
    (tmp_path / "bad.toml").write_text('problem = [1\n')
    with pytest.raises(ProblemFileError, match="invalid TOML"):
        load_spec(tmp_path / "bad.toml")


def test_shipped_example_spec():
    spec = load_spec(EXAMPLES / "sweep.toml")
    assert spec.n_points == 5 * 4 * 3 * 2 and spec.compute == ("solve",)
    assert spec.problem(spec.n_points - 1)["system"]["R"] == [[10.0, 0.0], [0.0, 10.0]]
