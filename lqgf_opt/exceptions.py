"""Exception classes of lqgf-opt.

Every exception raised on purpose by the package derives from
:class:`LqgfError` and also from the built-in exception a caller would
naturally catch (``ValueError`` for bad data, ``ImportError`` for a missing
optional dependency, ``RuntimeError`` for a failed numerical solve), so both
``except LqgfError`` and ``except ValueError`` work.
"""

from __future__ import annotations

__all__ = [
    "LqgfError",
    "ValidationError",
    "DimensionError",
    "ForecastError",
    "ProblemFileError",
    "OutputError",
    "ProblemTooLargeError",
    "SolverError",
    "StationaryError",
    "NotStabilizableError",
    "NotDetectableError",
    "UnitCircleModeError",
    "MissingDependencyError",
]


class LqgfError(Exception):
    """Base class of every error raised by lqgf-opt."""


class ValidationError(LqgfError, ValueError):
    """A value is invalid: NaN/inf, not symmetric, not PSD, out of range, ..."""


class DimensionError(ValidationError):
    """A matrix or list has the wrong shape or length."""


class ForecastError(ValidationError):
    """A forecast model or forecast portion is inconsistent with the problem."""


class ProblemFileError(ValidationError):
    """A problem file cannot be read: bad syntax, unknown or missing keys."""


class OutputError(LqgfError, OSError):
    """An output file or folder cannot be created or written."""


class ProblemTooLargeError(ValidationError):
    """A computation would need more memory than is available (refused before it starts).

    Attributes
    ----------
    estimate : object
        The size estimate (e.g. :class:`lqgf_opt.stacked.SizeEstimate`).
    largest_T : int or None
        The largest horizon of the same problem shape that fits.
    available : int or None
        Bytes that were available.
    """

    def __init__(self, message: str, *, estimate=None, largest_T: int | None = None,
                 available: int | None = None) -> None:
        super().__init__(message)
        self.estimate = estimate
        self.largest_T = largest_T
        self.available = available


class SolverError(LqgfError, RuntimeError):
    """A numerical solver did not return an optimal, accurate solution."""


class StationaryError(ValidationError):
    """A stationary (infinite-horizon) problem has no stabilising stationary solution.

    The subclasses say which condition fails; the message names the mode of A
    (its eigenvalue), the pair that fails the test and why it matters.
    """


class NotStabilizableError(StationaryError):
    """(A, B) is not stabilisable: a mode with |lambda| >= 1 that no input reaches."""


class NotDetectableError(StationaryError):
    """(A, C) is not detectable: a mode with |lambda| >= 1 that no output sees."""


class UnitCircleModeError(StationaryError):
    """A Riccati equation has no stabilising solution because of a mode on the unit circle.

    For the control equation: a mode with |lambda| = 1 that Q does not weight;
    for a filter equation: a mode with |lambda| = 1 that the filter's process
    noise (tilde-W, or W for the classical filter) does not excite.
    """


class MissingDependencyError(LqgfError, ImportError):
    """An optional dependency is not installed.

    The message names the extra to install, e.g. ``pip install 'lqgf-opt[cvxpy]'``.
    """


def missing_dependency(module: str, extra: str) -> MissingDependencyError:
    """Build the error for a missing optional dependency."""
    return MissingDependencyError(
        f"the optional dependency {module!r} is not installed; "
        f"install it with: pip install 'lqgf-opt[{extra}]'"
    )
