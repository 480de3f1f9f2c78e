"""The mutation script (benchmarks/mutation.py): its mutants apply, and a small run scores them."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import pytest

from conftest import ROOT


def _module():
    spec = importlib.util.spec_from_file_location("mutation", ROOT / "benchmarks" / "mutation.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("mutation", mod)   # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def test_every_mutant_applies_to_the_current_tree():
    # a refactoring that moves a mutated line must update the list, not silently drop a mutant
    mod = _module()
    assert len(mod.MUTANTS) >= 25
    assert len({m.id for m in mod.MUTANTS}) == len(mod.MUTANTS)
    for m in mod.MUTANTS:
        count = (ROOT / m.path).read_text().count(m.old)
        assert count == 1, f"{m.id}: {count} matches in {m.path}"
        assert m.old != m.new and m.kind in ("library", "check")
    modules = {m.path for m in mod.MUTANTS}
    for required in ("closed_form/riccati.py", "closed_form/kalman.py", "closed_form/coupling.py",
                     "closed_form/solver.py", "closed_form/controller.py", "model/forecast.py",
                     "stacked/structure.py", "stacked/casadi_backend.py", "verify/crosscheck.py"):
        assert any(p.endswith(required) for p in modules), required


@pytest.mark.slow
def test_mutation_script_scores_a_subset():
    cmd = [sys.executable, str(ROOT / "benchmarks" / "mutation.py"), "--jobs", "1",
           "--only", "controller-ff-sign,riccati-Lam-transpose",
           "--examples", "examples/scalar_R1.json", "--tests", "tests/test_verify_controller.py"]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900, check=True).stdout
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.startswith(("controller-", "riccati-"))}
    assert rows["controller-ff-sign"][3:5] == ["caught", "caught"]
    assert rows["riccati-Lam-transpose"][3:5] == ["missed", "missed"]   # equivalent: F' B' = B S^-1 B'
    assert "suite: 1/1" in out and "lqgf verify: 1/1" in out
