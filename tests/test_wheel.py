"""The package as users install it: a non-editable wheel, in a fresh venv, reproducing the paper.

The wheel is built from a copy of the packaged files (the checkout stays
clean) and installed into a new venv that sees the system's site-packages for
numpy, scipy, cvxpy, casadi and matplotlib.  An editable install of this
checkout may sit in those site-packages (CI installs with ``pip install -e``);
every check below runs in the venv's interpreter and first proves that the
imported ``lqgf_opt`` is the wheel's, with no source tree on sys.path.  Then
``lqgf reproduce --quick`` runs from an empty directory, so nothing can be
read from ``examples/``.
"""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGED = ["pyproject.toml", "README.md", "lqgf_opt"]
#: wall-clock bounds (s) of the steps; generous, the machine is shared
BUILD_TIMEOUT, RUN_TIMEOUT = 300, 600


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    env["PYTHONNOUSERSITE"] = "1"          # no user site-packages either
    env["MPLBACKEND"] = "Agg"
    return env


def _run(cmd: list[str], cwd: Path, timeout: float) -> subprocess.CompletedProcess:
    res = subprocess.run(cmd, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout)
    if res.returncode != 0 and "pip" in " ".join(cmd):
        pytest.fail(f"{' '.join(cmd)} failed ({res.returncode}):\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}")
    return res


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("src")
    for name in PACKAGED:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(path, src / name)
    out = tmp_path_factory.mktemp("dist")
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
          "--disable-pip-version-check", "-q", "-w", str(out), str(src)], src, BUILD_TIMEOUT)
    wheels = sorted(out.glob("lqgf_opt-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


@pytest.fixture(scope="module")
def venv_python(wheel, tmp_path_factory) -> Path:
    venv = tmp_path_factory.mktemp("venv")
    _run([sys.executable, "-m", "venv", "--system-site-packages", "--without-pip", str(venv)], venv, BUILD_TIMEOUT)
    py = venv / ("Scripts/python.exe" if os.name == "nt" else "bin/python")
    # the system pip installs into the venv; no index, no dependencies: they come from the system
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index",
          "--disable-pip-version-check", "-q", str(wheel)], venv, BUILD_TIMEOUT)
    return py


def test_the_wheel_holds_one_top_level_package_and_the_paper_problems(wheel):
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert tops == {"lqgf_opt"}
    problems = {Path(n).name for n in names if n.startswith("lqgf_opt/paper/problems/")}
    shipped = {p.name for p in (ROOT / "lqgf_opt" / "paper" / "problems").glob("*.json")}
    assert shipped and problems == shipped
    assert not any(n.startswith(("tests/", "examples/", "benchmarks/")) for n in names)


def test_the_venv_imports_the_wheel_not_the_source_tree(venv_python, tmp_path):
    probe = ("import json, os, sys, lqgf_opt, lqgf_opt.cli, lqgf_opt.paper; "
             "print(json.dumps({'file': lqgf_opt.__file__, 'prefix': sys.prefix, "
             "'path': [os.path.abspath(p) for p in sys.path]}))")
    res = _run([str(venv_python), "-c", probe], tmp_path, RUN_TIMEOUT)
    assert res.returncode == 0, res.stderr
    assert _foreign(json.loads(res.stdout)) == []


def _foreign(info: dict) -> list[str]:
    """What makes an interpreter import something else than its own installed lqgf_opt."""
    venv = Path(info["prefix"]).resolve()
    bad = [] if Path(info["file"]).resolve().is_relative_to(venv) else [f"lqgf_opt from {info['file']}"]
    for entry in info["path"]:
        p = Path(entry).resolve()
        if (p / "lqgf_opt" / "__init__.py").exists() and not p.is_relative_to(venv):
            bad.append(f"source tree on sys.path: {entry}")
    return bad


def test_the_shadowing_check_can_fail():
    info = {"prefix": "/nowhere/venv", "file": str(ROOT / "lqgf_opt" / "__init__.py"), "path": [str(ROOT)]}
    assert _foreign(info) == [f"lqgf_opt from {info['file']}", f"source tree on sys.path: {ROOT}"]


def test_reproduce_quick_from_an_empty_directory(venv_python, tmp_path):
    work = tmp_path / "empty"
    work.mkdir()
    lqgf = venv_python.parent / ("lqgf.exe" if os.name == "nt" else "lqgf")
    assert lqgf.exists(), "the wheel did not install the lqgf console script"
    res = _run([str(lqgf), "reproduce", "--quick", "--out", "r"], work, RUN_TIMEOUT)
    assert res.returncode == 0, f"exit {res.returncode}\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}"
    out = work / "r"
    assert (out / "REPORT.md").is_file() and (out / "REPORT.md").stat().st_size > 0
    claims = json.loads((out / "claims.json").read_text())
    failed = [c["id"] for c in claims["claims"] if c["passed"] is not True]
    assert claims["claims"] and failed == []
    summary = claims["summary"]
    assert summary["all_passed"] is True and summary["passed"] == summary["claims"] == len(claims["claims"])
    assert "PASS" in (out / "REPORT.md").read_text()
    assert sorted(p.name for p in work.iterdir()) == ["r"]   # nothing written beside --out


# ---------------------------------------------------------------------- import graph
def _first_party_tops() -> set[str]:
    """Top-level importable names of this checkout other than lqgf_opt (folders and modules)."""
    tops = set()
    for p in ROOT.iterdir():
        if p.name.startswith(".") or p.name == "lqgf_opt":
            continue
        if (p.is_dir() and any(p.glob("*.py"))) or p.suffix == ".py":
            tops.add(p.stem)
    return tops


def _imported_roots(path: Path) -> set[str]:
    roots = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            roots.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            roots.add(node.module.split(".")[0])
    return roots


def test_no_import_of_a_sibling_top_level_package():
    """Only lqgf_opt installs, and it imports no other folder of the checkout: no loop is possible."""
    siblings = _first_party_tops()
    assert {"tests", "benchmarks", "examples"} <= siblings  # the check sees the folders it guards against
    bad = {}
    for f in sorted((ROOT / "lqgf_opt").rglob("*.py")):
        hit = _imported_roots(f) & siblings
        if hit:
            bad[str(f.relative_to(ROOT))] = sorted(hit)
    assert bad == {}


def test_the_import_check_can_fail(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("import tests.conftest\nfrom benchmarks import _timing\nfrom . import x\nimport numpy\n")
    assert _imported_roots(f) & _first_party_tops() == {"tests", "benchmarks"}
