"""Impulse responses of a runnable policy: what users deploy, driven column by column.

A linear controller's input is linear in (y_0..y_t, revealed portions).  Run
the *real* policy object (``reset(batch)`` / ``step(y, revealed)``) on the
true plant with one batch entry per column of a
:class:`~lqgf_opt.stacked.StackedStructure`: entry c starts from the
impulse of column c (x_0, a noise sample, an unforecast disturbance, or a
forecast portion, handed to the policy when its schedule says).  The inputs
it returns are then exactly its u-responses to those columns, directly
comparable with the stacked program's optimum.

Probe columns of kind ``probe_n0`` (a portion in full coordinates) are
driven like portions.  ``probe_p`` columns (a state impulse known when it
enters) have no counterpart in the policy interface and are skipped.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lqgf_opt.stacked.structure import INIT, NOISE, PORTION, PROBE_N0, PROBE_P, UNFORECAST, StackedStructure

__all__ = ["law_columns", "policy_u_responses"]


def law_columns(structure: StackedStructure) -> np.ndarray:
    """Global columns on which the law is compared: primitives and ``probe_n0`` probes."""
    kind = structure.group_kind[structure.col_group]
    return np.nonzero(kind != PROBE_P)[0]


def policy_u_responses(policy: Any, structure: StackedStructure, schedule: Any = None,
                       columns: np.ndarray | None = None) -> np.ndarray:
    """Drive ``policy`` with the impulse of every column and record its inputs.

    Parameters
    ----------
    policy : Policy
        Any object with ``reset(batch)`` and ``step(y, revealed)`` (the
        :class:`lqgf_opt.Policy` protocol), e.g. ``solution.controller()``.
    structure : StackedStructure
        Defines the columns (covariance square roots of the primitives).
    schedule : array_like of int, shape (K,), optional
        Step at which each declared portion is handed to the policy; default
        the policy's ``reveal_schedule(forecast)`` if it has one, else tau.
    columns : array of int, optional
        Global columns to drive; default :func:`law_columns`.

    Returns
    -------
    ndarray, shape (T, m, len(columns))
        ``[t, :, c]``: u_t of the run started by column c.

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, solve
    >>> from lqgf_opt.stacked import build_structure
    >>> prob_sys = LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=3)
    >>> fc = Forecast.preview(1, horizon=3, H=2)
    >>> st = build_structure(prob_sys, fc)
    >>> policy_u_responses(solve(prob_sys, fc).controller(), st).shape
    (3, 1, 10)
    """
    from lqgf_opt.simulation.policies import reveal_schedule_of

    st = structure
    sysm, fc = st.system, st.forecast
    T, n = st.T, st.n
    cols = law_columns(st) if columns is None else np.asarray(columns, dtype=np.int64)
    Z = int(cols.size)
    kind = st.group_kind[st.col_group[cols]]
    ref = st.group_ref[st.col_group[cols]]
    entry = st.col_entry[cols]
    Gx = np.asarray(st.Gx)[:, cols].T                       # (Z, n)
    Gv = np.asarray(st.Gv)[:, cols].T                       # (Z, k)
    if schedule is None:
        schedule = reveal_schedule_of(policy, fc)
    schedule = np.asarray(schedule, dtype=np.int64)
    forecastish = np.isin(kind, (PORTION, PROBE_N0))
    state_impulse = np.isin(kind, (INIT, UNFORECAST)) | forecastish
    # rows (batch entries) of each declared portion's columns
    rows_of = {j: np.nonzero(forecastish & (ref == j))[0] for j in range(fc.K)}
    handed = [np.nonzero(schedule == t)[0] for t in range(T)]

    U = np.zeros((T, sysm.m, Z))
    if Z == 0:          # nothing random reaches the loop: no run to drive
        return U
    policy.reset(Z)
    x = np.where((state_impulse & (entry == 0))[:, None], Gx, 0.0)
    for t in range(T):
        y = x @ sysm.C[t].T + np.where(((kind == NOISE) & (ref == t))[:, None], Gv, 0.0)
        revealed: dict[int, np.ndarray] = {}
        for j in handed[t].tolist():
            i = int(fc.t[j])
            val = revealed.setdefault(i, np.zeros((Z, n)))
            rows = rows_of[j]
            val[rows] += Gx[rows]
        u = np.asarray(policy.step(y, revealed), dtype=float)
        U[t] = u.T
        x = x @ sysm.A[t].T + u @ sysm.B[t].T + np.where((state_impulse & (entry == t + 1))[:, None], Gx, 0.0)
    return U
