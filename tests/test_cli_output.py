"""Output of the command line: --out folders, --fields, the saving base, aligned tables (issue 8, items 5, 8)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from lqgf_opt import OutputError, ValidationError, load_problem, solve
from lqgf_opt.cli import main
from lqgf_opt.cli._format import align_points, number_column, percent_column, table
from lqgf_opt.cli.reproduce import prepare_output_dir

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
ROBOT = str(EXAMPLES / "robot.json")
TV = str(EXAMPLES / "time_varying.json")


def lqgf(*args):
    return subprocess.run([sys.executable, "-m", "lqgf_opt.cli", *args], capture_output=True, text=True,
                          timeout=120)


def one_clean_line(proc, fragment):
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("lqgf: error: ") and fragment in lines[0], proc.stderr


# ---------------------------------------------------------------- reproduce --out
def test_reproduce_out_is_a_file(tmp_path):
    target = tmp_path / "report.txt"
    target.write_text("not a folder")
    one_clean_line(lqgf("reproduce", "--quick", "--out", str(target)), f"--out: {target} is a file, not a folder")
    assert target.read_text() == "not a folder"


def test_reproduce_out_below_a_file(tmp_path):
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    out = blocker / "sub" / "dir"
    one_clean_line(lqgf("reproduce", "--quick", "--out", str(out)), f"cannot be created: {blocker} is a file")


def _readonly_bind_works(path: Path) -> bool:
    if shutil.which("unshare") is None:
        return False
    probe = subprocess.run(["unshare", "-m", "sh", "-c",
                            f"mount --bind '{path}' '{path}' && mount -o remount,bind,ro '{path}' && "
                            f"! touch '{path}/probe' 2>/dev/null"], capture_output=True, timeout=30)
    return probe.returncode == 0


@pytest.mark.parametrize("sub", ["", "new/folder"])
def test_reproduce_out_on_a_read_only_mount(tmp_path, sub):
    # root ignores permission bits, so unwritability is a read-only bind mount in a
    # private mount namespace (it disappears with the process)
    ro = tmp_path / "ro"
    ro.mkdir()
    if not _readonly_bind_works(ro):
        pytest.skip("cannot make a read-only bind mount here (needs unshare and mount rights)")
    out = ro / sub if sub else ro
    cmd = (f"mount --bind '{ro}' '{ro}' && mount -o remount,bind,ro '{ro}' && "
           f"exec '{sys.executable}' -m lqgf_opt.cli reproduce --quick --out '{out}'")
    proc = subprocess.run(["unshare", "-m", "sh", "-c", cmd], capture_output=True, text=True, timeout=120,
                          cwd=Path(__file__).resolve().parent.parent)
    what = "cannot create" if sub else "cannot write into"
    one_clean_line(proc, f"--out: {what} {out} (Read-only file system)")
    assert list(ro.iterdir()) == []


def test_prepare_output_dir_creates_parents_and_leaves_nothing(tmp_path):
    out = prepare_output_dir(tmp_path / "a" / "b")
    assert out.is_dir() and list(out.iterdir()) == []
    assert prepare_output_dir(out) == out  # an existing writable folder is fine
    (out / "f").write_text("")
    with pytest.raises(OutputError, match="is a file, not a folder") as info:
        prepare_output_dir(out / "f")
    assert isinstance(info.value, OSError)  # OutputError is also the built-in a caller would catch


# ---------------------------------------------------------------- solve --fields
def test_solve_fields_selects_keys_exactly():
    full = json.loads(lqgf("solve", ROBOT, "--json").stdout)
    proc = lqgf("solve", ROBOT, "--json", "--fields", "cost, K")
    assert proc.returncode == 0, proc.stderr
    part = json.loads(proc.stdout)
    assert list(part) == ["cost", "K"]
    assert part["cost"] == full["cost"] and part["K"] == full["K"]
    # --fields alone implies --json; order follows the full object, not the option
    part2 = json.loads(lqgf("solve", ROBOT, "--fields", "N0,horizon").stdout)
    assert list(part2) == ["horizon", "N0"] and part2["N0"] == full["N0"]
    # the full object keeps its keys
    assert list(full) == ["horizon", "dimensions", "cost", "P", "K", "Sigma", "L", "N0"]


@pytest.mark.parametrize("fields,fragment", [
    ("cost,Kx", "--fields: unknown field(s) Kx; choose from horizon,dimensions,cost,P,K,Sigma,L,N0"),
    (",", "--fields: empty list"),
])
def test_solve_fields_errors(fields, fragment):
    one_clean_line(lqgf("solve", ROBOT, "--fields", fields), fragment)


def test_to_json_fields_api():
    sol = solve(load_problem(ROBOT))
    assert list(sol.to_json(["cost"])) == ["cost"]
    with pytest.raises(ValidationError, match=r"unknown field\(s\) \['sigma'\]"):
        sol.to_json(["sigma"])


# ---------------------------------------------------------------- saving base
def test_solve_and_evaluate_state_and_share_the_saving_base(capsys):
    sol = solve(load_problem(ROBOT))
    pct = f"{100.0 * sol.cost.value / sol.cost.classical:.3f}%"
    assert main(["solve", ROBOT]) == 0
    text = capsys.readouterr().out
    assert re.search(r"saving vs classical\s+" + re.escape(pct), text)
    assert main(["evaluate", ROBOT, "--policy", "optimal", "classical"]) == 0
    text = capsys.readouterr().out
    assert "saving vs classical = (classical J - cost) / classical J" in text
    assert "above J* = (cost - J*) / J*" in text
    optimal_row = next(line for line in text.splitlines() if line.strip().startswith("optimal"))
    assert optimal_row.rstrip().endswith(pct)  # the same number in both commands


# ---------------------------------------------------------------- aligned tables
NUMBER = re.compile(r"-?\d+\.\d+(?:e[-+]\d+)?%?")


def point_columns(lines):
    """For each line, the character positions of the decimal points of its numbers."""
    return [[m.start() + m.group().index(".") for m in NUMBER.finditer(line)] for line in lines]


def assert_points_aligned(lines, min_lines):
    cols = point_columns(lines)
    assert len(lines) >= min_lines and all(cols), lines
    width = len(cols[0])
    assert all(len(c) == width for c in cols), lines
    for j in range(width):
        assert len({c[j] for c in cols}) == 1, "\n".join(lines)


STATIONARY = str(EXAMPLES / "robot_stationary.json")


@pytest.mark.parametrize("path", [ROBOT, TV, str(EXAMPLES / "scalar_R100.json"), STATIONARY])
def test_solve_cost_rows_aligned(capsys, path):
    assert main(["solve", path]) == 0
    lines = capsys.readouterr().out.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("  cost ")) + 1
    rows = [line for line in lines[start:start + 9] if NUMBER.search(line)]
    assert_points_aligned(rows, 9)
    if path == STATIONARY:  # savings per lag
        head = lines.index("  lag   Tr((P - N_0) hat-W)")
        assert_points_aligned(lines[head + 1:], 10)
    else:
        savings = [line for line in lines if line.startswith("    t=")]
        assert_points_aligned([line.split("tau=")[1] for line in savings], 5)


@pytest.mark.parametrize("path", [ROBOT, TV, STATIONARY])
def test_evaluate_table_aligned(capsys, path):
    assert main(["evaluate", path]) == 0
    lines = capsys.readouterr().out.splitlines()
    head = next(i for i, line in enumerate(lines) if line.lstrip().startswith("policy"))
    body = []
    for line in lines[head + 1:]:
        if not NUMBER.search(line):
            break
        body.append(line.replace("(clairvoyant bound)", ""))
    assert_points_aligned(body, 3)
    assert "saving vs classical = (classical" in "\n".join(lines)
    if path != STATIONARY:
        lower = [line for line in lines[head + len(body) + 1:] if NUMBER.search(line) and " - " in line]
        assert_points_aligned(lower, 3)


@pytest.mark.parametrize("path,first", [(ROBOT, 1), (STATIONARY, 3)])
def test_simulate_rows_aligned(capsys, path, first):
    assert main(["simulate", path, "--samples", "600", "--seed", "2", "--no-progress"]) == 0
    lines = capsys.readouterr().out.splitlines()[first:first + 5]
    firsts = [[p[0]] for p in point_columns(lines)]
    assert len({f[0] for f in firsts}) == 1, "\n".join(lines)


def test_format_helpers():
    assert number_column([1836.625033, 2292.263972, 1.1e-12], digits=7) == ["1836.625", "2292.264", "   0.000"]
    assert number_column([-1e-9, 2.0], digits=4) == ["0.000", "2.000"]      # no "-0.000"
    assert number_column([3e20, 1.5], digits=4) == ["3.000e+20", "1.500e+00"]  # too wide for fixed point
    assert number_column([1e-15, 2e-15], digits=3) == ["1.00e-15", "2.00e-15"]  # too many decimals
    assert percent_column([19.877, -14.9]) == [" 19.877%", "-14.900%"]
    assert align_points(["1.5", "-10.25", "3"]) == ["  1.5 ", "-10.25", "  3   "]
    assert table(["a", "b"], [["x"], ["1.0"]]) == ["  a    b", "  x  1.0"]
