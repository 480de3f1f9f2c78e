"""One chunk of blocks: run it on either path and reduce it to per-block statistics."""

from __future__ import annotations

import numpy as np

from .noise import BLOCK
from .plant import run_generic

__all__ = ["run_chunk"]


def run_chunk(payload: dict, first_block: int, nb: int) -> dict:
    T = payload["plan"].T
    samples, record = payload["samples"], payload["record"]
    start = first_block * BLOCK
    rec_hi = max(0, min(record, start + nb * BLOCK) - start)
    if payload["kind"] == "fast":
        costs, total, rec = payload["fast"].run(payload["seed"], first_block, nb, rec_hi)
    else:
        costs, total, rec = run_generic(payload, first_block, nb, rec_hi)
    # per-block statistics on the valid trajectories, each block on its own
    cnt = np.empty(nb, dtype=np.int64)
    s1 = np.empty(nb)
    m2 = np.empty(nb)
    s1t = np.empty((nb, T + 1))
    m2t = np.empty((nb, T + 1))
    for j in range(nb):
        nv = min(BLOCK, samples - (first_block + j) * BLOCK)
        J = np.ascontiguousarray(total[j, :nv])
        cnt[j] = nv
        s1[j] = J.sum()
        m2[j] = np.sum((J - s1[j] / nv) ** 2)
        ct = np.ascontiguousarray(costs[j, :, :nv])
        s1t[j] = ct.sum(axis=1)
        m2t[j] = np.sum((ct - (s1t[j] / nv)[:, None]) ** 2, axis=1)
    return {"first": first_block, "cnt": cnt, "s1": s1, "m2": m2, "s1t": s1t, "m2t": m2t, "rec": rec}
