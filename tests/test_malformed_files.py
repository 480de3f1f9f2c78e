"""Malformed problem files: every one exits 2 with one clean line on stderr (issue 8, item 4).

All cases run through the real command line, ``python -m lqgf_opt.cli solve``.
To keep the file fast, one subprocess runs ``python -m lqgf_opt.cli`` (via
``runpy``, as ``-m`` does) once per case; it records the exit status, stdout,
stderr, and any exception that escaped (a traceback).  A few cases also run
as separate ``python -m`` processes to show the two agree.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys

import pytest

BASE = {
    "horizon": 3,
    "system": {"A": [[1.0, 0.1], [0.0, 1.0]], "B": [[0.0], [0.1]], "C": [[1.0, 0.0]],
               "Q": [[1.0, 0.0], [0.0, 1.0]], "R": 0.1, "X": [[1.0, 0.0], [0.0, 1.0]], "V": 0.01},
    "forecast": {"model": "window", "W": [[0.001, 0.0], [0.0, 0.01]], "H": 2, "gamma": 0.7, "alpha": 0.8},
}


def edit(path, value=None, delete=False) -> str:
    d = copy.deepcopy(BASE)
    node = d
    for key in path[:-1]:
        node = node[key]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return json.dumps(d)


def stationary(path, value=None, delete=False) -> str:
    """A stationary (infinite-horizon) file with one edit."""
    d = json.loads(edit(("horizon",), "infinite"))
    node = d
    for key in path[:-1]:
        node = node[key]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return json.dumps(d)


def explicit(portions) -> str:
    return edit(("forecast",), {"model": "explicit", "unforecast": [[0.001, 0.0], [0.0, 0.01]],
                                "portions": portions})


BASE_TOML = """horizon = 3
[system]
A = [[1.0, 0.1], [0.0, 1.0]]
B = [[0.0], [0.1]]
C = [[1.0, 0.0]]
Q = [[1.0, 0.0], [0.0, 1.0]]
R = 0.1
X = [[1.0, 0.0], [0.0, 1.0]]
V = 0.01
[forecast]
model = "none"
W = [[0.001, 0.0], [0.0, 0.01]]
"""

# (id, suffix, file contents, fragment the one-line message must contain)
CASES = [
    ("string-entry", "json", edit(("system", "A"), [[1, "0.1"], [0, 1]]),
     "system.A: entry (0, 1) is the string '0.1'; expected a number"),
    ("bool-entry", "json", edit(("system", "Q"), [[True, 0], [0, 1]]),
     "system.Q: entry (0, 0) is a boolean (true); expected a number"),
    ("bool-matrix", "json", edit(("system", "R"), False),
     "system.R: expected a number or a matrix, found a boolean (false)"),
    ("string-matrix", "json", edit(("system", "R"), "0.1"),
     "system.R: expected a number or a matrix, found the string '0.1'"),
    ("null-matrix", "json", edit(("system", "R"), None),
     "system.R: expected a number or a matrix, found null"),
    ("null-entry", "json", edit(("system", "X"), [[1, None], [0, 1]]),
     "system.X: entry (0, 1) is null; expected a number"),
    ("ragged-rows", "json", edit(("system", "A"), [[1, 0.1], [0]]),
     "system.A: row 1 has 1 entries but row 0 has 2"),
    ("row-not-a-list", "json", edit(("system", "A"), [[1, 0.1], 0]),
     "system.A: row 1 is a number, but row 0 is a list"),
    ("huge-entry", "json", edit(("system", "Q"), [[1e308, 0], [0, 1e308]]),
     "system.Q: entry (0, 0) = 1e+308 is too large"),
    ("huge-integer", "json", edit(("system", "A"), [[10 ** 400, 0], [0, 1]]),
     "system.A: entry (0, 0) is too large to be a floating-point number"),
    ("nan-literal", "json", edit(("system", "A"), [[float("nan"), 0], [0, 1]]),
     "system.A: entry (0, 0) is not finite (nan)"),
    ("infinity-literal", "json", edit(("system", "C"), [[float("inf"), 0]]),
     "system.C: entry (0, 0) is not finite (inf)"),
    ("table-as-matrix", "json", edit(("system", "B"), {"rows": 2}),
     "system.B: expected a number or a matrix, found a table/object"),
    ("too-deep", "json", edit(("system", "X"), [[[1, 0], [0, 1]]]),
     "system.X: expected a matrix (a list of rows of numbers), found 3 levels of nested lists"),
    ("empty-matrix", "json", edit(("system", "X"), []), "system.X: matrix is empty, shape (0,)"),
    ("empty-row", "json", edit(("system", "R"), [[]]), "system.R: matrix is empty, shape (1, 0)"),
    ("empty-per-step-list", "json", edit(("system", "V"), []), "system.V: matrix is empty"),
    ("flat-list-wrong-length", "json", edit(("system", "V"), [0.01, 0.01]),
     "system.V: a flat list of numbers is read as one 1 x 1 matrix per step, which needs 4 of them, found 2"),
    ("flat-list-not-1x1", "json", edit(("system", "Q"), [1, 1, 1]),
     "system.Q: a flat list of numbers is read as per-step 1 x 1 matrices, but this field must be (2, 2)"),
    ("string-in-per-step-list", "json", edit(("system", "V"), [0.01, "0.01", 0.01, 0.01]),
     "system.V[1]: expected a number or a matrix, found the string '0.01'"),
    ("per-step-wrong-length", "json", edit(("system", "A"), [[[1, 0], [0, 1]]] * 2),
     "system.A: a time-varying list must have 3 matrices, found 2"),
    ("forecast-without-model", "json", edit(("forecast", "model"), delete=True),
     "forecast: missing required key 'model'; one of ['explicit', 'none', 'preview', 'window']"),
    ("model-is-a-list", "json", edit(("forecast", "model"), ["window"]),
     "forecast.model: must be one of ['explicit', 'none', 'preview', 'window'], found a list of 1 item(s)"),
    ("model-unknown", "json", edit(("forecast", "model"), "oracle"),
     "forecast.model: must be one of ['explicit', 'none', 'preview', 'window'], found 'oracle'"),
    ("gamma-string", "json", edit(("forecast", "gamma"), "0.7"),
     "forecast.gamma: expected a number, found the string '0.7'"),
    ("H-bool", "json", edit(("forecast", "H"), True),
     "forecast.H: expected an integer, found a boolean (true)"),
    ("H-zero", "json", edit(("forecast", "H"), 0), "forecast.H: must be at least 1, found 0"),
    ("horizon-string", "json", edit(("horizon",), "3"),
     'horizon: expected an integer >= 1 or "infinite", found the string \'3\''),
    ("horizon-null", "json", edit(("horizon",), None), 'horizon: expected an integer >= 1 or "infinite", found null'),
    ("horizon-fraction", "json", edit(("horizon",), 2.5), 'horizon: expected an integer >= 1 or "infinite", found 2.5'),
    ("horizon-negative", "json", edit(("horizon",), -3), "horizon: must be at least 1, found -3"),
    ("stationary-without-model", "json", stationary(("forecast", "model"), delete=True),
     "forecast: missing required key 'model'; one of ['explicit', 'none', 'preview', 'window']"),
    ("stationary-string-entry", "json", stationary(("system", "A"), [[1, 0.1], ["0", 1]]),
     "system.A: entry (1, 0) is the string '0'; expected a number"),
    ("stationary-complex-like", "json", stationary(("system", "R"), {"re": 0.1, "im": 0.0}),
     "system.R: expected a number or a matrix, found a table/object"),
    ("unknown-key", "json", edit(("system", "S"), 1), "system: unknown key(s) ['S']"),
    ("duplicate-key", "json", json.dumps(BASE)[:-1] + ', "horizon": 4}',
     "key 'horizon' appears twice in one object"),
    ("name-not-string", "json", edit(("name",), 7), "name: expected a string, found the number 7"),
    ("forecast-not-table", "json", edit(("forecast",), "window"),
     "forecast: expected a table/object, found the string 'window'"),
    ("portions-not-list", "json", explicit({"t": 0}), "forecast.portions: expected a list"),
    ("portion-is-string", "json", explicit(["abc"]),
     "forecast.portions[0]: expected a {t, tau, cov} table or a (t, tau, cov) tuple, found the string 'abc'"),
    ("portion-t-string", "json", explicit([{"t": "1", "tau": 0, "cov": [[0.001, 0], [0, 0.01]]}]),
     "forecast.portions[0].t: expected an integer, found the string '1'"),
    ("portion-cov-null", "json", explicit([{"t": 1, "tau": 0, "cov": None}]),
     "forecast.portions[0].cov: expected a number or a matrix, found null"),
    ("portion-tau-after-t", "json", explicit([{"t": 1, "tau": 2, "cov": [[0.001, 0], [0, 0.01]]}]),
     "forecast.portions[0].tau: tau=2 > t=1"),
    ("asymmetric-Q", "json", edit(("system", "Q"), [[1, 0.5], [0, 1]]),
     "system.Q[0]: covariance/weight matrix is not symmetric"),
    ("indefinite-R", "json", edit(("system", "R"), -0.1), "system.R[0]: must be positive definite"),
    ("B-wrong-rows", "json", edit(("system", "B"), [[0.0], [0.1], [1.0]]),
     "system.B: Incompatible dimensions of B matrix; expected (2, any) but found (3, 1)"),
    ("top-level-array", "json", "[1, 2, 3]", "problem: expected a table/object, found a list of 3 item(s)"),
    ("invalid-json", "json", '{"horizon": 3,', "invalid JSON at line 1"),
    ("empty-file", "json", "", "invalid JSON at line 1, column 1"),
    ("deeply-nested-json", "json", "[" * 100000 + "]" * 100000, "nested too deeply"),
    ("not-utf8", "json", b'{"name": "\xff"}', "not UTF-8 text"),
    ("toml-string-entry", "toml", BASE_TOML.replace("R = 0.1", 'R = "0.1"'),
     "system.R: expected a number or a matrix, found the string '0.1'"),
    ("toml-date-entry", "toml", BASE_TOML.replace("R = 0.1", "R = [[1979-05-27]]"),
     "system.R: entry (0, 0) is a date/time (1979-05-27); expected a number"),
    ("toml-bool-entry", "toml", BASE_TOML.replace("V = 0.01", "V = [[true]]"),
     "system.V: entry (0, 0) is a boolean (true); expected a number"),
    ("invalid-toml", "toml", "horizon = = 3", "invalid TOML"),
    ("unsupported-suffix", "yaml", "horizon: 3", "unsupported file type '.yaml'"),
]

DRIVER = r"""
import io, json, runpy, sys, traceback, warnings
warnings.simplefilter("always")  # every warning is shown, not only its first occurrence
out = []
for path in sys.argv[1:]:
    sys.argv = ["lqgf", "solve", path]
    so, se = io.StringIO(), io.StringIO()
    sys.stdout, sys.stderr = so, se
    try:
        runpy.run_module("lqgf_opt.cli", run_name="__main__", alter_sys=True)
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    except BaseException:
        se.write(traceback.format_exc())
        code = "escaped"
    sys.stdout, sys.stderr = sys.__stdout__, sys.__stderr__
    out.append({"code": code, "stdout": so.getvalue(), "stderr": se.getvalue()})
print(json.dumps(out))
"""


def _write(directory, case) -> str:
    name, suffix, content, _ = case
    path = directory / f"{name}.{suffix}"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return str(path)


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    directory = tmp_path_factory.mktemp("malformed")
    paths = [_write(directory, c) for c in CASES]
    proc = subprocess.run([sys.executable, "-c", DRIVER, *paths], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return dict(zip([c[0] for c in CASES], json.loads(proc.stdout)))


def _assert_clean(code, stdout, stderr, fragment):
    assert code == 2, stderr
    assert stdout == ""
    lines = stderr.splitlines()
    assert len(lines) == 1, stderr  # one line: no warning, no traceback
    assert lines[0].startswith("lqgf: error: ")
    assert fragment in lines[0], lines[0]


def test_enough_kinds():
    assert len(CASES) >= 20 and len({c[0] for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_malformed_file_is_a_clean_error(outcomes, case):
    res = outcomes[case[0]]
    _assert_clean(res["code"], res["stdout"], res["stderr"], case[3])


@pytest.mark.parametrize("name", ["string-entry", "huge-entry", "forecast-without-model", "deeply-nested-json"])
def test_real_python_m_agrees(tmp_path, name):
    case = next(c for c in CASES if c[0] == name)
    path = _write(tmp_path, case)
    proc = subprocess.run([sys.executable, "-m", "lqgf_opt.cli", "solve", path],
                          capture_output=True, text=True, timeout=120)
    _assert_clean(proc.returncode, proc.stdout, proc.stderr, case[3])
