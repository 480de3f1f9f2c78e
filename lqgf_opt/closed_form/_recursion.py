"""Exact shortcuts for the sequential recursions over long time-invariant stretches.

A recursion state that repeats bit for bit under bitwise-identical step data
repeats forever after, with the same period: each step is a deterministic
function of (state, data).  Detecting such a cycle (fixed point or short
period; floating-point iterations often settle into a 2- or 4-cycle) lets the
rest of a constant stretch be copied.  The result is bitwise the same as
running every step.
"""

from __future__ import annotations

import numpy as np

#: Longest cycle looked for.
MAX_PERIOD = 8
#: Look for a cycle every this many steps (the check costs about as much as a step).
CHECK_EVERY = 16


def same_as_next(*arrays: np.ndarray) -> np.ndarray:
    """``out[t]`` is True when every array is bitwise equal at t and t+1."""
    length = arrays[0].shape[0]
    out = np.ones(max(length - 1, 0), dtype=bool)
    for arr in arrays:
        out &= np.all(arr[1:] == arr[:-1], axis=tuple(range(1, arr.ndim)))
    return out


def data_runs(same: np.ndarray, length: int) -> tuple[np.ndarray, np.ndarray]:
    """For steps 0..length-1: first and last step of the constant-data run holding each step.

    ``same[t]`` says whether step t and step t+1 use identical data.
    """
    idx = np.arange(length, dtype=np.int64)
    starts = np.ones(length, dtype=bool)
    starts[1:] = ~same[: length - 1]
    lo = np.maximum.accumulate(np.where(starts, idx, 0))
    ends = np.ones(length, dtype=bool)
    ends[:-1] = ~same[: length - 1]
    hi = np.minimum.accumulate(np.where(ends, idx, length - 1)[::-1])[::-1]
    return lo, hi


def period(states: np.ndarray, at: int, offsets: range, *extra: np.ndarray) -> int:
    """Smallest p in ``offsets`` with ``states[at] == states[at + sign*p]`` bitwise (0: none).

    ``offsets`` holds signed offsets; ``extra`` arrays must match too.
    """
    ref = states[at]
    key = ref.flat[0]  # cheap necessary condition before the full comparison
    for p in offsets:
        other = states[at + p]
        if other.flat[0] == key and np.array_equal(ref, other) and all(
            np.array_equal(e[at], e[at + p]) for e in extra
        ):
            return abs(p)
    return 0
