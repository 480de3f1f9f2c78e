"""A problem: a system plus a forecast, and the JSON/TOML problem-file format.

File layout (JSON shown; TOML uses the same keys)::

    {
      "name": "optional", "description": "optional",
      "horizon": 50,
      "system": {"A": ..., "B": ..., "C": ..., "Q": ..., "R": ..., "X": ..., "V": ..., "QT": optional},
      "forecast": {"model": "window", "W": ..., "H": 5, "gamma": 0.5, "alpha": 1.0,
                   "convention": "lookahead"},
      "constraints": optional list, see :mod:`lqgf_opt.model.constraints`
    }

Each system entry is one matrix or a list of per-step matrices (T of them for
A, B, Q, R; T+1 for C, V); a flat list of numbers is one 1 x 1 matrix per step.
``"horizon": "infinite"`` is the stationary problem: one constant matrix per
entry, X optional, no QT, and the same forecast models (``explicit`` portions
are ``{lag, cov}``).  Forecast models: ``window`` (W, H, gamma, alpha,
optional convention), ``preview`` (W, H), ``none`` (W), ``explicit``
(unforecast, portions = list of {t, tau, cov}).  ``system`` may also carry
``x0_mean`` (an n-vector) and ``w_mean`` (one n-vector or T of them).
"""

from __future__ import annotations

import copy
import json
import numbers
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..exceptions import ProblemFileError, ValidationError
from .constraints import ChanceConstraint, ExpectedConstraint, parse_constraints
from ._validate import describe
from .forecast import FORECAST_MODELS, Forecast
from .stationary import INFINITE, StationarySystem, is_infinite
from .system import LQGSystem

__all__ = ["Problem", "as_problem", "load_problem", "parse_problem", "read_data_file"]

_TOP_KEYS = {"horizon", "system", "forecast", "name", "description", "constraints"}
_SYSTEM_KEYS = {"A", "B", "C", "Q", "R", "X", "V", "QT", "x0_mean", "w_mean"}
_SYSTEM_REQUIRED = _SYSTEM_KEYS - {"QT", "x0_mean", "w_mean"}


@dataclass(frozen=True, eq=False)
class Problem:
    """A system, its forecast model, optional constraints and metadata.

    Attributes
    ----------
    system : LQGSystem
    forecast : Forecast
    name, description : str
    constraints : tuple of ChanceConstraint / ExpectedConstraint
        Pass the ``constraints`` list of a problem file (a list of dicts); it
        is validated and boxes are expanded (:func:`~lqgf_opt.model.constraints.parse_constraints`).
        Empty: the problem of the closed form.
    constraint_specs : list of dict
        The constraints as declared (what :meth:`to_dict` writes back).
    """

    system: LQGSystem
    forecast: Forecast
    name: str = ""
    description: str = ""
    constraints: tuple = ()
    constraint_specs: list = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        self.forecast.check_against(self.system.T, self.system.n)
        items = list(self.constraints)
        if items and all(isinstance(c, (ChanceConstraint, ExpectedConstraint)) for c in items):
            specs = self.constraint_specs or [c.as_dict() for c in items]
            parsed = tuple(items)
        elif items:
            if self.stationary:
                raise ProblemFileError("constraints: not supported for a stationary "
                                       "(horizon \"infinite\") problem")
            specs = copy.deepcopy(items)
            s = self.system
            parsed = parse_constraints(items, n=s.n, m=s.m, T=s.T)
        else:
            specs, parsed = [], ()
        object.__setattr__(self, "constraints", parsed)
        object.__setattr__(self, "constraint_specs", specs)

    @property
    def constrained(self) -> bool:
        """True when the problem declares constraints (solved by the stacked program)."""
        return bool(self.constraints)

    @property
    def stationary(self) -> bool:
        """True for an infinite-horizon problem (``"horizon": "infinite"``)."""
        return isinstance(self.system, StationarySystem)

    def __repr__(self) -> str:
        named = f"name={self.name!r}, " if self.name else ""
        cons = f", {len(self.constraints)} constraints" if self.constraints else ""
        return f"Problem({named}system={self.system!r}, forecast={self.forecast!r}{cons})"

    def with_forecast(self, forecast: Forecast) -> "Problem":
        """The same system and constraints with another forecast."""
        return Problem(self.system, forecast, self.name, self.description,
                       self.constraints, self.constraint_specs)

    def with_system(self, system: LQGSystem) -> "Problem":
        """Another system (same dimensions) with this forecast; constraints re-validated."""
        return Problem(system, self.forecast, self.name, self.description,
                       copy.deepcopy(self.constraint_specs))

    def with_constraints(self, constraints: Any) -> "Problem":
        """The same problem with another ``constraints`` list (``()``: none)."""
        return Problem(self.system, self.forecast, self.name, self.description, list(constraints))

    def unconstrained(self) -> "Problem":
        """The same problem without its constraints."""
        return Problem(self.system, self.forecast, self.name, self.description)

    def to_dict(self) -> dict[str, Any]:
        """The problem-file representation (round-trips through :func:`parse_problem`)."""
        out: dict[str, Any] = {}
        if self.name:
            out["name"] = self.name
        if self.description:
            out["description"] = self.description
        out["horizon"] = INFINITE if self.stationary else self.system.T
        out["system"] = self.system.to_dict()
        out["forecast"] = self.forecast.to_dict()
        if self.constraint_specs:
            out["constraints"] = copy.deepcopy(self.constraint_specs)
        return out


def as_problem(system: "Problem | LQGSystem", forecast: "Forecast | None" = None, *,
               caller: str = "as_problem") -> Problem:
    """The one reading of the "a Problem, or a system and its forecast" arguments.

    Parameters
    ----------
    system : Problem or LQGSystem
        A whole problem (then ``forecast`` is omitted), or the system.
    forecast : Forecast, optional
        Required with a system.
    caller : str
        The function named in the error messages.

    Returns
    -------
    Problem
        ``system`` itself when it is a Problem.

    Raises
    ------
    TypeError
        A Problem with a separate forecast, or a system without one.
    DimensionError
        The forecast's horizon or state dimension differs from the system's.

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast
    >>> sysm = LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=3)
    >>> prob = as_problem(sysm, Forecast.none(1, horizon=3))
    >>> as_problem(prob) is prob
    True
    """
    if isinstance(system, Problem):
        if forecast is not None:
            raise TypeError(f"{caller}(problem) takes no separate forecast")
        return system
    if forecast is None:
        raise TypeError(f"{caller}(system, forecast): forecast is required")
    return Problem(system, forecast)


def _check_keys(obj: Any, where: str, required: set[str], optional: set[str]) -> Mapping[str, Any]:
    if not isinstance(obj, Mapping):
        raise ProblemFileError(f"{where}: expected a table/object, found {describe(obj)}")
    unknown = set(obj) - required - optional
    if unknown:
        allowed = ", ".join(sorted(required | optional))
        raise ProblemFileError(f"{where}: unknown key(s) {sorted(unknown)}; allowed keys: {allowed}")
    missing = required - set(obj)
    if missing:
        raise ProblemFileError(f"{where}: missing required key(s) {sorted(missing)}")
    return obj


def _forecast_table(fd: Any) -> tuple[Mapping[str, Any], str]:
    """The ``forecast`` table and its model name, with the keys checked for that model."""
    if not isinstance(fd, Mapping):
        raise ProblemFileError(f"forecast: expected a table/object, found {describe(fd)}")
    if "model" not in fd:
        raise ProblemFileError(f"forecast: missing required key 'model'; one of {sorted(FORECAST_MODELS)}")
    model = fd["model"]
    if not isinstance(model, str) or model not in FORECAST_MODELS:
        found = repr(model) if isinstance(model, str) else describe(model)
        raise ProblemFileError(f"forecast.model: must be one of {sorted(FORECAST_MODELS)}, found {found}")
    spec = FORECAST_MODELS[model]
    _check_keys(fd, f"forecast (model {model!r})", set(spec.required) | {"model"}, set(spec.optional))
    return fd, model


def _check_horizon(value: Any) -> None:
    """A file's horizon is an integer >= 1 or "infinite"; say both when it is neither."""
    if is_infinite(value):
        return
    integral = isinstance(value, numbers.Integral) or (isinstance(value, float) and value.is_integer())
    if isinstance(value, (bool, np.bool_)) or not integral:
        found = repr(value) if isinstance(value, float) else describe(value)
        raise ValidationError(f'horizon: expected an integer >= 1 or "infinite", found {found}')


def parse_problem(data: Any) -> Problem:
    """Build a :class:`Problem` from the decoded contents of a problem file.

    Raises
    ------
    ProblemFileError
        Unknown or missing keys, or a wrong type where a table is expected.
    DimensionError, ValidationError, ForecastError
        Invalid matrices or forecast parameters (the message names the field).
    """
    top = _check_keys(data, "problem", {"horizon", "system", "forecast"}, _TOP_KEYS - {"horizon", "system", "forecast"})
    for key in ("name", "description"):
        if key in top and not isinstance(top[key], str):
            raise ProblemFileError(f"{key}: expected a string, found {describe(top[key])}")
    _check_horizon(top["horizon"])
    if is_infinite(top["horizon"]):
        return _parse_stationary(top)
    sysd = _check_keys(top["system"], "system", _SYSTEM_REQUIRED, {"QT", "x0_mean", "w_mean"})
    system = LQGSystem.create(
        sysd["A"], sysd["B"], sysd["C"], sysd["Q"], sysd["R"], sysd["X"], sysd["V"],
        horizon=top["horizon"], QT=sysd.get("QT"),
        x0_mean=sysd.get("x0_mean"), w_mean=sysd.get("w_mean"),
    )
    fd, model = _forecast_table(top["forecast"])
    forecast = FORECAST_MODELS[model].build(fd, system.T, system.n)
    cons = top.get("constraints", [])
    if not isinstance(cons, list):
        raise ProblemFileError(f"constraints: expected a list of tables, found {type(cons).__name__}")
    return Problem(system, forecast, top.get("name", ""), top.get("description", ""), cons)


def _parse_stationary(top: Mapping[str, Any]) -> Problem:
    """``"horizon": "infinite"``: constant matrices (X optional, no QT), a stationary forecast."""
    if top.get("constraints"):
        raise ProblemFileError("constraints: not supported for a stationary (horizon \"infinite\") problem")
    sysd = _check_keys(top["system"], "system", _SYSTEM_REQUIRED - {"X"}, {"X"})
    system = StationarySystem.create(sysd["A"], sysd["B"], sysd["C"], sysd["Q"], sysd["R"],
                                     sysd.get("X"), sysd["V"])
    fd, model = _forecast_table(top["forecast"])
    forecast = FORECAST_MODELS[model].build(fd, INFINITE, system.n)
    return Problem(system, forecast, top.get("name", ""), top.get("description", ""))


def read_data_file(path: str | Path) -> tuple[Any, bytes]:
    """Decode a JSON or TOML file (by its suffix) into Python data.

    Problem files and the files that refer to them (sweep specs) are read the
    same way: UTF-8 only, a key repeated in one JSON object is an error, and
    every failure is a :class:`ProblemFileError` naming the file.

    Returns
    -------
    data : Any
        The decoded document.
    raw : bytes
        The file's bytes (hashed by callers that must detect a changed file).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".json", ".toml"):
        raise ProblemFileError(f"{path}: unsupported file type {suffix!r}; use .json or .toml")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ProblemFileError(f"{path}: cannot read file ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8")
        data = json.loads(text, object_pairs_hook=_unique_keys) if suffix == ".json" else tomllib.loads(text)
    except UnicodeDecodeError as exc:
        raise ProblemFileError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise ProblemFileError(f"{path}: invalid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ProblemFileError(f"{path}: invalid TOML: {exc}") from None
    except _DuplicateKey as exc:
        raise ProblemFileError(f"{path}: key {exc.args[0]!r} appears twice in one object") from None
    except RecursionError:
        raise ProblemFileError(f"{path}: nested too deeply to be read") from None
    return data, raw


def load_problem(path: str | Path) -> Problem:
    """Read a ``.json`` or ``.toml`` problem file.

    Raises
    ------
    ProblemFileError
        The file is missing, unreadable, not valid JSON/TOML, or has bad keys.
    DimensionError, ValidationError, ForecastError
        Invalid contents.

    Examples
    --------
    >>> prob = load_problem("examples/scalar_R1.json")  # doctest: +SKIP
    """
    path = Path(path)
    data, _ = read_data_file(path)
    try:
        return parse_problem(data)
    except RecursionError:  # a file nested just below the decoder's limit
        raise ProblemFileError(f"{path}: nested too deeply to be a problem file") from None


class _DuplicateKey(Exception):
    pass


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """JSON objects with a repeated key are errors (json keeps the last one silently)."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out
