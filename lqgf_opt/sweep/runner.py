"""Executors: run the pending points of a store locally (all cores) or on a Dask cluster.

Both executors call the same :func:`lqgf_opt.sweep.tasks.run_batch` on
batches of ``(index, descriptor)`` points and hand the rows back to the
client, which alone writes the store (workers need no shared disk).  The rows
do not depend on where or in which batch a point ran, so the local and the
Dask results are bit-identical (``seconds`` aside).

Batches start with one point and grow to about :data:`TARGET_BATCH_S`
seconds of work, measured from the rows' ``seconds``; finished rows are
flushed to the store at least every :data:`FLUSH_S` seconds, so an
interrupted run loses at most the batches in flight and the last few seconds.

Worker failures:

- local: a worker process that dies (killed, out of memory, segfault) breaks
  the process pool; the pool is restarted and the batches in flight are
  submitted again; a batch that broke it :data:`MAX_TRIES` times is split into
  single points, and a single point that did is recorded as an error row;
- Dask: the scheduler reruns the tasks of a lost worker elsewhere; a batch it
  gives up on (``KilledWorker``) is split and retried the same way.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import os
import pickle
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ..exceptions import LqgfError, ValidationError, missing_dependency
from .store import ResultStore
from .tasks import run_batch

__all__ = ["RunSummary", "run", "default_workers", "TARGET_BATCH_S", "FLUSH_S", "MAX_TRIES"]

#: Target seconds of work per batch (small enough to balance load and to lose little on a kill).
TARGET_BATCH_S = 0.5
#: Largest batch.
MAX_BATCH = 2000
#: Buffered rows are written to the store at least this often (seconds) ...
FLUSH_S = 2.0
#: ... and whenever this many are buffered.
FLUSH_ROWS = 5000
#: Tries of a batch whose worker died before it is split (and of a point before it is an error).
MAX_TRIES = 3

_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def default_workers() -> int:
    """The CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


@dataclass
class RunSummary:
    """What a run did.

    Attributes
    ----------
    total : int
        Points of the job.
    already : int
        Points found in the store at the start.
    computed : int
        Points computed and stored by this run.
    errors : int
        Rows of this run with ``status == "error"``.
    seconds : float
        Wall-clock time of this run.
    workers : int
        Worker processes (local) or threads (Dask).
    executor : str
        ``"inline"``, ``"local"`` or ``"dask"``.
    files : int
        Part files written by this run.
    write_seconds : float
        Time spent writing the store.
    """

    total: int
    already: int
    computed: int = 0
    errors: int = 0
    seconds: float = 0.0
    workers: int = 1
    executor: str = "inline"
    files: int = 0
    write_seconds: float = 0.0


# ---------------------------------------------------------------------- client-side bookkeeping
class _Sink:
    """Buffers finished rows and flushes them to the store."""

    def __init__(self, store: ResultStore, summary: RunSummary, bar, on_rows, flush_s: float) -> None:
        self.store, self.summary, self.bar, self.on_rows = store, summary, bar, on_rows
        self.flush_s = flush_s
        self.buffer: list[dict] = []
        self.last = time.monotonic()
        self.point_s: list[float] = []

    def add(self, rows: list[dict]) -> None:
        self.buffer.extend(rows)
        self.summary.computed += len(rows)
        self.summary.errors += sum(r.get("status") == "error" for r in rows)
        self.point_s.extend(float(r.get("seconds") or 0.0) for r in rows)
        if len(self.point_s) > 200:
            del self.point_s[:-200]
        if self.bar is not None:
            self.bar.update(len(rows))
        if len(self.buffer) >= FLUSH_ROWS or time.monotonic() - self.last >= self.flush_s:
            self.flush()
        if self.on_rows is not None:
            self.on_rows(self.summary.already + self.summary.computed)

    def flush(self) -> None:
        if self.buffer:
            t0 = time.perf_counter()
            self.store.write(sorted(self.buffer, key=lambda r: r["point"]))
            self.summary.write_seconds += time.perf_counter() - t0
            self.summary.files += 1
            self.buffer = []
        self.last = time.monotonic()

    def seconds_per_point(self) -> float | None:
        return float(np.mean(self.point_s)) if self.point_s else None


class _Batcher:
    """Cuts the pending indices into batches of adaptive size."""

    def __init__(self, pending: np.ndarray, describe: Callable[[int], Any], workers: int, sink: _Sink) -> None:
        self.pending, self.describe, self.workers, self.sink = pending, describe, workers, sink
        self.pos = 0
        self.retry: list[tuple[list, int]] = []  # (batch, tries so far)

    def size(self) -> int:
        per = self.sink.seconds_per_point()
        left = len(self.pending) - self.pos
        if per is None:
            return 1
        n = int(TARGET_BATCH_S / max(per, 1e-6))
        # several batches per worker until the end, so the last ones finish together
        n = min(n, max(1, math.ceil(left / (4 * self.workers))), MAX_BATCH)
        return max(1, n)

    def next(self) -> tuple[list, int] | None:
        if self.retry:
            return self.retry.pop()
        if self.pos >= len(self.pending):
            return None
        n = self.size()
        idx = self.pending[self.pos: self.pos + n]
        self.pos += len(idx)
        return [(int(i), self.describe(int(i))) for i in idx], 0

    def failed(self, batch: list, tries: int, why: str) -> list[dict] | None:
        """Requeue a batch whose worker died; rows for points that keep killing workers."""
        tries += 1
        if tries < MAX_TRIES:
            self.retry.append((batch, tries))
            return None
        if len(batch) > 1:
            self.retry.extend(([p], 0) for p in batch)
            return None
        return [{"_failed": batch[0], "_why": why}]


def _dead_rows(task: Any, items: list[dict]) -> list[dict]:
    """Error rows for points whose worker died MAX_TRIES times."""
    out = []
    for it in items:
        index, desc = it["_failed"]
        row = task.failure_row(index, desc, f"worker: the process running this point died {MAX_TRIES} "
                                            f"times ({it['_why']})")
        out.append(row)
    return out


# ---------------------------------------------------------------------- entry point
def run(task: Any, store: ResultStore, describe: Callable[[int], Any], *, workers: int | None = None,
        scheduler: str | None = None, progress: bool | None = None, desc: str = "sweep",
        on_rows: Callable[[int], None] | None = None, flush_seconds: float = FLUSH_S) -> RunSummary:
    """Compute and store every point of ``store`` not stored yet.

    Parameters
    ----------
    task : object
        Picklable, with ``run(index, descriptor) -> row`` and
        ``failure_row(index, descriptor, message) -> row``.
    store : ResultStore
    describe : callable
        ``describe(index)`` gives the point's descriptor (evaluated on the client).
    workers : int, optional
        Local worker processes (default: every CPU); 1 runs in this process.
        Ignored with ``scheduler``.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:port``).
    progress : bool, optional
        tqdm bar on stderr; default when stderr is a terminal.
    desc : str
        Label of the progress bar.
    on_rows : callable, optional
        Called with the number of stored-or-buffered points after each batch.
    flush_seconds : float
        Finished rows are written at least this often (and at the end).

    Returns
    -------
    RunSummary

    Raises
    ------
    MissingDependencyError
        ``scheduler`` without dask.distributed (extra ``dask``), or
        ``progress=True`` without tqdm (extra ``progress``).
    LqgfError
        The scheduler cannot be reached, or a worker raised outside a point.
    """
    pending = store.pending()
    summary = RunSummary(total=store.n_points, already=store.n_points - len(pending))
    t0 = time.perf_counter()
    bar = _bar(progress, store.n_points, summary.already, desc)
    if not flush_seconds > 0:
        raise ValidationError(f"--flush (flush_seconds): must be > 0 seconds, found {flush_seconds}")
    sink = _Sink(store, summary, bar, on_rows, float(flush_seconds))
    try:
        if len(pending) == 0:
            pass
        elif scheduler is not None:
            _run_dask(task, pending, describe, scheduler, sink, summary)
        else:
            w = default_workers() if workers is None else int(workers)
            if w < 1:
                raise ValidationError(f"--workers (workers): must be at least 1, found {w}")
            w = min(w, len(pending))
            summary.workers = w
            if w == 1:
                _run_inline(task, pending, describe, sink)
            else:
                _run_local(task, pending, describe, w, sink, summary)
    finally:
        sink.flush()  # finished rows survive an interrupt or an infrastructure error
        if bar is not None:
            bar.close()
        summary.seconds = time.perf_counter() - t0
    return summary


def _bar(progress: bool | None, total: int, initial: int, desc: str):
    if progress is None:
        progress = sys.stderr.isatty()
    if not progress:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        if progress is True:
            raise missing_dependency("tqdm", "progress") from None
        return None
    return tqdm(total=total, initial=initial, desc=desc, unit="pt", file=sys.stderr, dynamic_ncols=True,
                smoothing=0.1)


def _run_inline(task, pending, describe, sink: _Sink) -> None:
    batcher = _Batcher(pending, describe, 1, sink)
    while (item := batcher.next()) is not None:
        sink.add(run_batch(task, item[0]))


# ---------------------------------------------------------------------- local processes
_TASK: Any = None


def _init_worker(payload: bytes) -> None:
    global _TASK
    _TASK = pickle.loads(payload)


def _local_batch(batch: list) -> list[dict]:
    return run_batch(_TASK, batch)


def _start_method() -> str:
    method = multiprocessing.get_start_method(allow_none=True)
    if method:
        return method
    if sys.platform in ("win32", "darwin"):
        return "spawn"
    return "forkserver" if sys.version_info >= (3, 14) else "fork"


@contextlib.contextmanager
def _single_threaded_blas():
    """BLAS threads off in the worker processes started inside (an explicit user setting wins).

    The workers already fill the cores; BLAS threads inside them would
    oversubscribe.  Children read these variables when their BLAS loads.
    """
    saved = {v: os.environ.get(v) for v in _THREAD_VARS}
    for v in _THREAD_VARS:
        os.environ.setdefault(v, "1")
    try:
        yield
    finally:
        for v, val in saved.items():
            if val is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = val


def _new_pool(payload: bytes, workers: int):
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context(_start_method())
    return ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                               initargs=(payload,))


def _run_local(task, pending, describe, workers: int, sink: _Sink, summary: RunSummary) -> None:
    summary.executor = "local"
    payload = pickle.dumps(task, protocol=pickle.HIGHEST_PROTOCOL)
    batcher = _Batcher(pending, describe, workers, sink)
    with _single_threaded_blas():
        _local_loop(task, payload, batcher, workers, sink)


def _local_loop(task, payload: bytes, batcher: _Batcher, workers: int, sink: _Sink) -> None:
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures.process import BrokenProcessPool

    pool = _new_pool(payload, workers)
    inflight: dict = {}

    def harvest(futs) -> bool:
        """Rows of finished futures to the sink; batches of a broken pool back to the queue."""
        broken = False
        for fut in futs:
            batch, tries = inflight.pop(fut)
            try:
                rows = fut.result()
            except BrokenProcessPool as exc:
                broken = True
                dead = batcher.failed(batch, tries, f"BrokenProcessPool: {exc}")
                if dead:
                    sink.add(_dead_rows(task, dead))
                continue
            sink.add(rows)
        return broken

    try:
        while True:
            if batcher.retry:
                # A batch that was in flight when a worker died runs alone, so a death is
                # blamed on the batch that caused it and on no other.
                if inflight:
                    broken = harvest(wait(inflight).done)
                else:
                    item = batcher.retry.pop()
                    inflight[pool.submit(_local_batch, item[0])] = item
                    broken = harvest(wait(inflight).done)
            else:
                while len(inflight) < 2 * workers and (item := batcher.next()) is not None:
                    inflight[pool.submit(_local_batch, item[0])] = item
                if not inflight:
                    break
                broken = harvest(wait(inflight, return_when=FIRST_COMPLETED).done)
                if broken:
                    # the other batches in flight die with the pool: collect what finished, requeue the rest
                    broken = harvest(wait(inflight).done) or broken
            if broken:
                pool.shutdown(wait=True, cancel_futures=True)
                pool = _new_pool(payload, workers)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)  # interrupted: do not wait for running batches
        raise
    pool.shutdown(wait=True)  # idle workers exit at once; waiting reaps them


# ---------------------------------------------------------------------- Dask
def _distributed():
    try:
        import distributed
    except ImportError:
        raise missing_dependency("dask.distributed", "dask") from None
    return distributed


def _probe(address: str) -> None:
    """Fail fast (instead of after the connect timeout) when nothing listens at a tcp:// address."""
    import socket
    from urllib.parse import urlsplit

    if not address.startswith("tcp://"):
        return
    try:
        parts = urlsplit(address)
        host, port = parts.hostname, parts.port
    except ValueError:
        raise ValidationError(f"--scheduler {address}: not an address like tcp://host:port") from None
    if not host or not port:
        raise ValidationError(f"--scheduler {address}: not an address like tcp://host:port")
    try:
        socket.create_connection((host, port), timeout=10).close()
    except OSError as exc:
        raise LqgfError(f"--scheduler {address}: cannot connect to a Dask scheduler "
                        f"({exc.strerror or exc})") from None


def _run_dask(task, pending, describe, address: str, sink: _Sink, summary: RunSummary) -> None:
    import uuid

    distributed = _distributed()
    summary.executor = "dask"
    _probe(address)
    try:
        client = distributed.Client(address, timeout="30s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise LqgfError(f"--scheduler {address}: cannot connect to a Dask scheduler ({exc})") from None
    try:
        threads = sum(client.nthreads().values())
        if threads == 0:
            client.wait_for_workers(1, timeout=60)
            threads = sum(client.nthreads().values())
        summary.workers = threads
        batcher = _Batcher(pending, describe, threads, sink)
        task_f = client.scatter(task, broadcast=True, hash=False)
        token = uuid.uuid4().hex[:12]
        seq = 0
        inflight: dict = {}

        def submit(ac=None) -> list:
            nonlocal seq
            new = []
            while len(inflight) < 2 * threads and (item := batcher.next()) is not None:
                seq += 1
                fut = client.submit(run_batch, task_f, item[0], key=f"lqgf-batch-{token}-{seq}", pure=False)
                inflight[fut.key] = (fut, item)
                new.append(fut)
                if ac is not None:
                    ac.add(fut)
            return new

        ac = distributed.as_completed(submit(), loop=client.loop, raise_errors=False)
        for fut in ac:
            _, (batch, tries) = inflight.pop(fut.key)
            if fut.status == "finished":
                sink.add(fut.result())
            else:
                try:
                    exc = fut.exception()
                except Exception as err:  # noqa: BLE001 - a cancelled future raises instead of returning
                    exc = err
                if type(exc).__name__ != "KilledWorker":
                    raise LqgfError(f"a Dask worker failed outside the points ({type(exc).__name__}: {exc}); "
                                    "is lqgf-opt installed on every worker?")
                dead = batcher.failed(batch, MAX_TRIES - 1, f"KilledWorker: {exc}")
                if dead:
                    sink.add(_dead_rows(task, dead))
            fut.release()
            submit(ac)
    finally:
        client.close()
