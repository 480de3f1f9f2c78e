"""The paper's problem files ship twice: as package data (what an installed wheel
reproduces from) and in ``examples/`` (what users open).  They must be one file."""

from __future__ import annotations

from importlib import resources

from conftest import EXAMPLES


def test_shipped_problem_files_are_the_examples():
    shipped = resources.files("lqgf_opt.paper") / "problems"
    names = sorted(p.name for p in shipped.iterdir() if p.name.endswith(".json"))
    assert names == ["robot.json", "scalar_R1.json", "scalar_R100.json"]
    for name in names:
        assert (shipped / name).read_bytes() == (EXAMPLES / name).read_bytes(), (
            f"lqgf_opt/paper/problems/{name} differs from examples/{name}: copy one onto the other")
