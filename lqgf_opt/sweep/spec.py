"""Sweep specifications: a base problem file, a grid of overrides, explicit points and seeds.

A spec is a TOML or JSON file::

    problem = "examples/robot.json"   # relative to the spec file's folder
    compute = ["solve"]               # any of: solve, evaluate, simulate, verify

    [grid]                            # full product of the lists
    "forecast.gamma" = [0.0, 0.5, 1.0]
    "forecast.H" = [1, 3, 5]

    [[points]]                        # explicit overrides (optional)
    "system.R*" = 0.1                 # a key ending in "*" scales the base value
    [[points]]
    "system.R*" = 10.0

    seeds = [0, 1, 2]                 # repeat every point per seed (simulate only)

    [simulate]                        # options of the computations (all optional)
    samples = 10000
    policy = "optimal"
    [evaluate]
    policies = ["optimal", "classical"]
    [verify]
    backend = "cvxpy"

Keys are dotted paths into the problem file; a path segment that is an integer
indexes a list (``"constraints.0.risk"``, ``"system.A.0.2"``).  Every segment
but the last must exist in the base file; the last may add a key to a table
(the problem parser rejects keys it does not know).

The points of a spec are the product ``grid x points x seeds`` in that order
(the last grid key varies fastest, seeds innermost): with only a grid, its
product; with only points, the list; with both, every explicit point is
combined with every grid point (their keys must differ).  Point ``i`` is a pure
function of the spec, so an interrupted sweep can resume by index.
"""

from __future__ import annotations

import hashlib
import json
import math
import numbers
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from ..exceptions import ProblemFileError, ValidationError
from ..model.problem import read_data_file

__all__ = [
    "COMPUTE", "MAX_POINTS", "SweepSpec", "load_spec", "parse_spec", "apply_overrides",
    "canonical_json", "problem_hash", "column_kind",
]

#: Computations a sweep can run per point.
COMPUTE = ("solve", "evaluate", "simulate", "verify")

#: Largest number of points a sweep accepts (the client keeps one int64 per point).
MAX_POINTS = 10_000_000

_SPEC_KEYS = {"problem", "compute", "grid", "points", "seeds", "simulate", "evaluate", "verify",
              "name", "description"}
_OPTION_KEYS = {
    "simulate": {"samples": 10000, "policy": "optimal", "seed": 0},
    "evaluate": {"policies": ["optimal", "classical", "filter-only"]},
    "verify": {"backend": "all", "qp_solver": "piqp"},
}
#: Most trajectories a simulate point may ask for (each point runs in one worker).
MAX_SAMPLES = 10_000_000


def canonical_json(obj: Any) -> str:
    """Deterministic JSON text: sorted keys, no spaces, floats as ``repr``.

    Raises
    ------
    ValidationError
        NaN or infinity, or a value JSON cannot represent.
    """
    try:
        return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"problem: cannot be written as JSON ({exc})") from None


def problem_hash(problem: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of the canonical JSON of a problem-file dictionary.

    Two points with the same hash are the same problem; the hash does not
    depend on key order, the file format, or how the point was produced.

    Examples
    --------
    >>> problem_hash({"a": 1, "b": [1.5]}) == problem_hash({"b": [1.5], "a": 1})
    True
    """
    return hashlib.sha256(canonical_json(problem).encode("ascii")).hexdigest()


# ---------------------------------------------------------------------- paths
def _segments(key: str, where: str) -> list[str]:
    if not isinstance(key, str) or not key:
        raise ProblemFileError(f"{where}: keys must be non-empty dotted paths, found {key!r}")
    parts = key.split(".")
    if any(not p for p in parts):
        raise ProblemFileError(f"{where}: {key!r} has an empty path segment")
    return parts


def _scale(value: Any, factor: float, key: str) -> Any:
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, list)):
        raise ValidationError(f"{key}: a key ending in '*' scales a number or a matrix; "
                              f"the base value is {type(value).__name__}")
    if isinstance(value, list):
        return [_scale(v, factor, key) for v in value]
    return float(value) * factor


def _set_path(node: Any, parts: Sequence[str], value: Any, key: str, scale: bool) -> Any:
    """A copy of ``node`` with ``value`` at ``parts``; only the containers on the path are copied."""
    head, rest = parts[0], parts[1:]
    here = key[: len(key) - len(".".join(rest)) - (1 if rest else 0)]
    if isinstance(node, list):
        try:
            i = int(head)
        except ValueError:
            raise ValidationError(f"{key}: {here!r} indexes a list; expected an integer, found {head!r}") from None
        if not 0 <= i < len(node):
            raise ValidationError(f"{key}: index {i} out of range ({here.rsplit('.', 1)[0]!r} has "
                                  f"{len(node)} entries)")
        out = list(node)
        if rest:
            out[i] = _set_path(node[i], rest, value, key, scale)
        else:
            out[i] = _scale(node[i], value, key) if scale else value
        return out
    if isinstance(node, Mapping):
        out = dict(node)
        if rest:
            if head not in node:
                raise ValidationError(f"{key}: {here!r} is not in the base problem")
            out[head] = _set_path(node[head], rest, value, key, scale)
        elif scale:
            if head not in node:
                raise ValidationError(f"{key}: {here!r} is not in the base problem, so it cannot be scaled")
            out[head] = _scale(node[head], value, key)
        else:
            out[head] = value
        return out
    raise ValidationError(f"{key}: {here.rsplit('.', 1)[0]!r} is a {type(node).__name__}, not a table or a list")


def apply_overrides(base: Mapping[str, Any], overrides: Sequence[tuple[str, Any]]) -> dict[str, Any]:
    """The problem dictionary ``base`` with dotted-path overrides applied in order.

    Parameters
    ----------
    base : dict
        Decoded problem file (not modified).
    overrides : sequence of (key, value)
        ``key`` is a dotted path; integer segments index lists.  A key ending
        in ``"*"`` multiplies the base value (a number or nested lists of
        numbers) by ``value``.

    Returns
    -------
    dict

    Raises
    ------
    ValidationError
        A path that does not exist in ``base``, or a bad index.

    Examples
    --------
    >>> apply_overrides({"forecast": {"H": 5}}, [("forecast.H", 3)])
    {'forecast': {'H': 3}}
    >>> apply_overrides({"system": {"R": [[1, 0], [0, 2]]}}, [("system.R*", 10)])
    {'system': {'R': [[10.0, 0.0], [0.0, 20.0]]}}
    """
    out: Any = base
    for key, value in overrides:
        scale = key.endswith("*")
        path = key[:-1] if scale else key
        if scale and (isinstance(value, bool) or not isinstance(value, numbers.Real)
                      or not math.isfinite(value)):
            raise ValidationError(f"{key}: a scale factor must be a finite number, found {value!r}")
        out = _set_path(out, _segments(path, key), value, path + ("*" if scale else ""), scale)
    return dict(out)


# ---------------------------------------------------------------------- columns
def column_kind(values: Sequence[Any]) -> str:
    """Parquet kind of a grid column: ``bool``, ``int``, ``float``, ``str`` or ``json``.

    Mixed ints and floats give ``float``; anything else that is not one scalar
    type (matrices, tables, mixtures) is stored as JSON text.
    """
    vals = [v for v in values if v is not None]
    if vals and all(isinstance(v, bool) for v in vals):
        return "bool"
    if vals and all(isinstance(v, numbers.Integral) and not isinstance(v, bool) for v in vals):
        return "int"
    if vals and all(isinstance(v, numbers.Real) and not isinstance(v, bool) for v in vals):
        return "float"
    if vals and all(isinstance(v, str) for v in vals):
        return "str"
    return "json"


def column_value(value: Any, kind: str) -> Any:
    """``value`` as stored in a column of ``kind`` (None stays None)."""
    if value is None:
        return None
    if kind == "float":
        return float(value)
    if kind == "int":
        return int(value)
    if kind == "json":
        return canonical_json(value)
    return value


# ---------------------------------------------------------------------- the spec
@dataclass(frozen=True, eq=False)
class SweepSpec:
    """A parsed sweep specification.

    Attributes
    ----------
    source : str
        Path of the spec file (or ``"<spec>"``).
    problem_path : Path
        The base problem file, resolved.
    base : dict
        Its decoded contents.
    base_sha256 : str
        SHA-256 of the base file's bytes (a changed base is detected on resume).
    compute : tuple of str
    grid : tuple of (key, tuple of values)
    points : tuple of tuple of (key, value)
    seeds : tuple of int or None
    options : dict
        ``{"simulate": {...}, "evaluate": {...}, "verify": {...}}`` with defaults filled in.
    columns : tuple of (name, kind)
        One per grid or point key, in order of first appearance.
    """

    source: str
    problem_path: Path
    base: dict
    base_sha256: str
    compute: tuple
    grid: tuple
    points: tuple
    seeds: tuple | None
    options: dict
    columns: tuple

    @property
    def n_points(self) -> int:
        """Number of points: product of the grid sizes x explicit points x seeds."""
        return _count(self.grid, self.points, self.seeds)

    def point(self, i: int) -> tuple[tuple[tuple[str, Any], ...], int | None]:
        """Overrides and seed of point ``i`` (0 <= i < n_points)."""
        if not 0 <= i < self.n_points:
            raise IndexError(f"point {i} out of range 0..{self.n_points - 1}")
        seed = None
        if self.seeds:
            i, s = divmod(i, len(self.seeds))
            seed = self.seeds[s]
        explicit: tuple = ()
        if self.points:
            i, p = divmod(i, len(self.points))
            explicit = self.points[p]
        picks = []
        for key, values in reversed(self.grid):
            i, j = divmod(i, len(values))
            picks.append((key, values[j]))
        return tuple(reversed(picks)) + tuple(explicit), seed

    def problem(self, i: int) -> dict[str, Any]:
        """The problem dictionary of point ``i``."""
        overrides, _ = self.point(i)
        return apply_overrides(self.base, overrides)

    def identity(self) -> dict[str, Any]:
        """What must match for a stored sweep to be resumed: everything but the base's contents."""
        return {
            "compute": list(self.compute),
            "grid": [[k, list(v)] for k, v in self.grid],
            "points": [[list(kv) for kv in p] for p in self.points],
            "seeds": None if self.seeds is None else list(self.seeds),
            "options": self.options,
            "problem": str(self.problem_path),
        }


def _count(grid, points, seeds) -> int:
    n = math.prod(len(v) for _, v in grid) if grid else 1
    if points:
        n *= len(points)
    if seeds:
        n *= len(seeds)
    return n


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a spec file (TOML or JSON) and its base problem file.

    Raises
    ------
    ProblemFileError
        Unreadable files, unknown keys, wrong types.
    ValidationError
        A grid or point key that does not exist in the base problem, an
        invalid option, or more than :data:`MAX_POINTS` points.
    """
    path = Path(path)
    data, _ = read_data_file(path)
    return parse_spec(data, base_dir=path.parent, source=str(path))


def _fail(source: str, msg: str) -> ProblemFileError:
    return ProblemFileError(f"{source}: {msg}")


def _options(data: Mapping[str, Any], source: str) -> dict:
    out = {}
    for section, defaults in _OPTION_KEYS.items():
        given = data.get(section, {})
        if not isinstance(given, Mapping):
            raise _fail(source, f"{section}: expected a table of options")
        unknown = set(given) - set(defaults)
        if unknown:
            raise _fail(source, f"{section}: unknown option(s) {sorted(unknown)}; allowed: {sorted(defaults)}")
        out[section] = {**defaults, **given}
    sim = out["simulate"]
    for name, lo, hi in (("samples", 2, MAX_SAMPLES), ("seed", 0, None)):
        v = sim[name]
        if isinstance(v, bool) or not isinstance(v, int) or v < lo or (hi is not None and v > hi):
            bound = f"between {lo} and {hi}" if hi is not None else f">= {lo}"
            raise _fail(source, f"simulate.{name}: expected an integer {bound}, found {v!r}")
    if not isinstance(sim["policy"], str):
        raise _fail(source, f"simulate.policy: expected a policy name, found {sim['policy']!r}")
    pols = out["evaluate"]["policies"]
    if (not isinstance(pols, list) or not pols or not all(isinstance(p, str) for p in pols)
            or len(set(pols)) != len(pols)):
        raise _fail(source, "evaluate.policies: expected a non-empty list of distinct policy names")
    ver = out["verify"]
    if ver["backend"] not in ("cvxpy", "casadi", "all"):
        raise _fail(source, f"verify.backend: must be one of cvxpy, casadi, all; found {ver['backend']!r}")
    if not isinstance(ver["qp_solver"], str):
        raise _fail(source, "verify.qp_solver: expected a solver name")
    return out


def parse_spec(data: Any, *, base_dir: str | Path = ".", source: str = "<spec>") -> SweepSpec:
    """Validate decoded spec contents; see :func:`load_spec`.

    Parameters
    ----------
    data : dict
        The decoded spec.
    base_dir : path
        Folder the ``problem`` path is relative to (the spec file's folder).
    source : str
        Name used in error messages.

    Examples
    --------
    >>> spec = parse_spec({"problem": "robot.json", "grid": {"forecast.H": [1, 3]}},
    ...                   base_dir="examples")  # doctest: +SKIP
    >>> spec.n_points  # doctest: +SKIP
    2
    """
    if not isinstance(data, Mapping):
        raise _fail(source, "expected a table of spec keys")
    unknown = set(data) - _SPEC_KEYS
    if unknown:
        raise _fail(source, f"unknown key(s) {sorted(unknown)}; allowed keys: {', '.join(sorted(_SPEC_KEYS))}")
    if not isinstance(data.get("problem"), str) or not data["problem"]:
        raise _fail(source, "problem: expected the path of the base problem file")
    problem_path = (Path(base_dir) / data["problem"]).resolve()
    if not problem_path.is_file():
        raise _fail(source, f"problem: {problem_path} does not exist (the path is relative to the "
                            "spec file's folder)")
    base, raw = read_data_file(problem_path)
    if not isinstance(base, Mapping):
        raise _fail(source, f"problem: {problem_path} does not hold a table")

    compute = data.get("compute", ["solve"])
    if isinstance(compute, str):
        compute = [compute]
    if (not isinstance(compute, list) or not compute or any(c not in COMPUTE for c in compute)
            or len(set(compute)) != len(compute)):
        raise _fail(source, f"compute: expected a non-empty list of distinct names from {list(COMPUTE)}, "
                            f"found {compute!r}")
    compute = tuple(c for c in COMPUTE if c in compute)

    grid_in = data.get("grid", {})
    if not isinstance(grid_in, Mapping):
        raise _fail(source, "grid: expected a table of dotted keys and lists of values")
    grid = []
    for key, values in grid_in.items():
        _segments(key.rstrip("*") if isinstance(key, str) else key, f"{source}: grid")
        if not isinstance(values, list) or not values:
            raise _fail(source, f"grid.{key!r}: expected a non-empty list of values")
        grid.append((key, tuple(values)))

    points_in = data.get("points", [])
    if not isinstance(points_in, list) or not all(isinstance(p, Mapping) for p in points_in):
        raise _fail(source, "points: expected a list of tables of dotted keys and values")
    points = []
    for j, p in enumerate(points_in):
        if not p:
            raise _fail(source, f"points[{j}]: empty (an explicit point overrides at least one key)")
        for key in p:
            _segments(key.rstrip("*"), f"{source}: points[{j}]")
            if key in grid_in:
                raise _fail(source, f"points[{j}].{key!r}: also a grid key; a key is either swept or set per point")
        points.append(tuple(p.items()))

    seeds = data.get("seeds")
    if seeds is not None:
        if isinstance(seeds, int) and not isinstance(seeds, bool):
            if seeds < 1:
                raise _fail(source, f"seeds: a count must be >= 1, found {seeds}")
            seeds = list(range(seeds))
        if (not isinstance(seeds, list) or not seeds
                or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds)
                or len(set(seeds)) != len(seeds)):
            raise _fail(source, "seeds: expected a count or a list of distinct integers >= 0")
        if "simulate" not in compute:
            raise _fail(source, "seeds: only simulate uses seeds; add \"simulate\" to compute or remove seeds")
        seeds = tuple(seeds)

    options = _options(data, source)
    n = _count(grid, points, seeds)
    if n > MAX_POINTS:
        raise ValidationError(f"{source}: the spec has {n:,} points; at most {MAX_POINTS:,} fit one sweep "
                              "(split it into several specs)")

    keys: dict[str, list] = {}
    for key, values in grid:
        keys.setdefault(key, []).extend(values)
    for p in points:
        for key, value in p:
            keys.setdefault(key, []).append(value)
    reserved = set(RESERVED_COLUMNS)
    for key in keys:
        if key in reserved:
            raise _fail(source, f"{key!r}: clashes with a result column; such a key cannot be swept")
    columns = tuple((key, column_kind(vals)) for key, vals in keys.items())

    spec = SweepSpec(
        source=source, problem_path=problem_path, base=dict(base),
        base_sha256=hashlib.sha256(raw).hexdigest(), compute=compute, grid=tuple(grid),
        points=tuple(points), seeds=seeds, options=options, columns=columns,
    )
    # every path must exist in the base: try each value once (values are checked by the parser later)
    for key, values in grid:
        for v in values:
            apply_overrides(spec.base, [(key, v)])
    for p in points:
        apply_overrides(spec.base, p)
    return spec


#: Result columns a grid key may not be named after.
RESERVED_COLUMNS = ("point", "seed", "problem_hash", "status", "error", "seconds")
