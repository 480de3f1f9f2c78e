"""A problem: a system plus a forecast, and the JSON/TOML problem-file format.

File layout (JSON shown; TOML uses the same keys)::

    {
      "name": "optional", "description": "optional",
      "horizon": 50,
      "system": {"A": ..., "B": ..., "C": ..., "Q": ..., "R": ..., "X": ..., "V": ..., "QT": optional},
      "forecast": {"model": "window", "W": ..., "H": 5, "gamma": 0.5, "alpha": 1.0,
                   "convention": "lookahead"}
    }

Each system entry is one matrix or a list of per-step matrices (T of them for
A, B, Q, R; T+1 for C, V); a flat list of numbers is one 1 x 1 matrix per step.
``"horizon": "infinite"`` is the stationary problem: one constant matrix per
entry, X optional, no QT, and the same forecast models (``explicit`` portions
are ``{lag, cov}``).  Forecast models: ``window`` (W, H, gamma, alpha,
optional convention), ``preview`` (W, H), ``none`` (W), ``explicit``
(unforecast, portions = list of {t, tau, cov}).
"""

from __future__ import annotations

import json
import numbers
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..exceptions import ProblemFileError, ValidationError
from ._validate import describe
from .forecast import FORECAST_MODELS, Forecast
from .stationary import INFINITE, StationarySystem, is_infinite
from .system import LQGSystem

__all__ = ["Problem", "as_problem", "load_problem", "parse_problem"]

_TOP_KEYS = {"horizon", "system", "forecast", "name", "description"}
_SYSTEM_KEYS = {"A", "B", "C", "Q", "R", "X", "V", "QT"}
_SYSTEM_REQUIRED = _SYSTEM_KEYS - {"QT"}


@dataclass(frozen=True, eq=False)
class Problem:
    """A system, its forecast model and optional metadata."""

    system: LQGSystem
    forecast: Forecast
    name: str = ""
    description: str = ""

    def __post_init__(self) -> None:
        self.forecast.check_against(self.system.T, self.system.n)

    @property
    def stationary(self) -> bool:
        """True for an infinite-horizon problem (``"horizon": "infinite"``)."""
        return isinstance(self.system, StationarySystem)

    def __repr__(self) -> str:
        named = f"name={self.name!r}, " if self.name else ""
        return f"Problem({named}system={self.system!r}, forecast={self.forecast!r})"

    def with_forecast(self, forecast: Forecast) -> "Problem":
        """The same system with another forecast."""
        return Problem(self.system, forecast, self.name, self.description)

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
    sysd = _check_keys(top["system"], "system", _SYSTEM_REQUIRED, {"QT"})
    system = LQGSystem.create(
        sysd["A"], sysd["B"], sysd["C"], sysd["Q"], sysd["R"], sysd["X"], sysd["V"],
        horizon=top["horizon"], QT=sysd.get("QT"),
    )
    fd, model = _forecast_table(top["forecast"])
    forecast = FORECAST_MODELS[model].build(fd, system.T, system.n)
    return Problem(system, forecast, top.get("name", ""), top.get("description", ""))


def _parse_stationary(top: Mapping[str, Any]) -> Problem:
    """``"horizon": "infinite"``: constant matrices (X optional, no QT), a stationary forecast."""
    sysd = _check_keys(top["system"], "system", _SYSTEM_REQUIRED - {"X"}, {"X"})
    system = StationarySystem.create(sysd["A"], sysd["B"], sysd["C"], sysd["Q"], sysd["R"],
                                     sysd.get("X"), sysd["V"])
    fd, model = _forecast_table(top["forecast"])
    forecast = FORECAST_MODELS[model].build(fd, INFINITE, system.n)
    return Problem(system, forecast, top.get("name", ""), top.get("description", ""))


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
        raise ProblemFileError(f"{path}: nested too deeply to be a problem file") from None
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
