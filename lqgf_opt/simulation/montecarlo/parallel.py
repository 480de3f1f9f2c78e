"""Worker processes: chunks run in a process pool; results are combined in block order by the caller."""

from __future__ import annotations

import os
import pickle
import sys
from typing import Any

from ...exceptions import LqgfError, ValidationError
from .chunk import run_chunk
from .noise import BLOCK

__all__ = ["run_parallel"]

_WORKER_PAYLOAD: dict | None = None
_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _default_start_method() -> str:
    """Python's default start method on this platform, without fixing it."""
    if sys.platform == "win32" or sys.platform == "darwin":
        return "spawn"
    return "forkserver" if sys.version_info >= (3, 14) else "fork"


def _worker_init(payload: Any, pickled: bool) -> None:
    global _WORKER_PAYLOAD
    _WORKER_PAYLOAD = pickle.loads(payload) if pickled else payload


def _worker_chunk(first_block: int, nb: int) -> dict:
    assert _WORKER_PAYLOAD is not None  # set by _worker_init (internal invariant, not validation)
    return run_chunk(_WORKER_PAYLOAD, first_block, nb)


def run_parallel(payload: dict, tasks: list, workers: int, samples: int, bar: Any, name: str,
                  start_method: str | None) -> list[dict]:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    # resolve the name ourselves: get_context(None) would fix the process-wide default
    method = start_method or multiprocessing.get_start_method(allow_none=True) or _default_start_method()
    try:
        ctx = multiprocessing.get_context(method)
    except ValueError:
        raise ValidationError(
            f"start_method: must be one of {multiprocessing.get_all_start_methods()}, found {start_method!r}"
        ) from None
    forked = ctx.get_start_method() == "fork"
    if forked:
        init = (payload, False)      # inherited by the children, never pickled
    else:
        try:
            init = (pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL), True)
        except Exception as exc:  # noqa: BLE001 - any pickling failure means "not picklable"
            raise ValidationError(
                f"policy {name!r}: cannot be sent to worker processes ({type(exc).__name__}: {exc}); "
                "use workers=1 or start_method='fork'"
            ) from None
    results = []
    # The workers already use the cores; BLAS threads inside them would oversubscribe.
    # Spawned processes read these when their BLAS loads (an explicit user setting wins).
    saved = {v: os.environ.get(v) for v in _THREAD_VARS}
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                             initializer=_worker_init, initargs=init) as ex:
        try:
            for v in _THREAD_VARS:
                os.environ.setdefault(v, "1")
            futs = [ex.submit(_worker_chunk, b0, nb) for b0, nb in tasks]
        finally:
            for v, val in saved.items():
                if val is None:
                    os.environ.pop(v, None)
                else:
                    os.environ[v] = val
        try:
            for fut in as_completed(futs):
                res = fut.result()
                results.append(res)
                if bar is not None:
                    b0, nb = res["first"], res["cnt"].size
                    bar.update(min(samples, (b0 + nb) * BLOCK) - b0 * BLOCK)
        except BrokenProcessPool as exc:
            hint = "" if forked else (
                "; a script that runs simulate(workers > 1) with the spawn or forkserver start method "
                "must guard its entry point with `if __name__ == '__main__':`")
            raise LqgfError(f"simulate: a worker process died ({exc}){hint}") from None
        finally:
            for f in futs:
                f.cancel()
    return results
