"""The resumable result store: a Parquet dataset in a folder, written by one client.

Layout of a store folder::

    _manifest.json        what was run: the spec's identity, the base file's SHA-256, the columns
    _lock                 locked (fcntl) while a run writes; the kernel drops it if the run dies
    part-000001.parquet   one file per flushed chunk of finished rows
    part-000002.parquet
    ...

Every part file is written to a hidden temporary file in the same folder,
fsynced, then renamed into place with :func:`os.replace`, which is atomic: a
run killed at any moment (SIGKILL included) leaves whole part files and at
most one stray ``.tmp-*`` file, which readers ignore (pyarrow skips names
starting with ``.`` or ``_``) and the next run deletes.  The points already
stored are read back from the ``point`` column, so a resumed run computes
only the others: none is lost and none is repeated.

Load the results with ``pyarrow.parquet.read_table(DIR)`` (or
``pandas.read_parquet(DIR)``), or :func:`read_results`, which also works on a
store with no rows yet.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import re
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..exceptions import LqgfError, ValidationError, missing_dependency

__all__ = ["FORMAT", "ResultStore", "read_results", "arrow_schema"]

#: Format tag written to the manifest.
FORMAT = "lqgf-sweep/1"

MANIFEST = "_manifest.json"
LOCK = "_lock"
#: Store folders locked by this process.
_HELD: set[str] = set()
_PART = re.compile(r"^part-(\d{6,})\.parquet$")


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise missing_dependency("pyarrow", "sweep") from None
    return pa, pq


def arrow_schema(columns: Sequence[tuple[str, str]]):
    """The pyarrow schema of (name, kind) columns; ``json`` columns are strings."""
    pa, _ = _pyarrow()
    types = {"int": pa.int64(), "float": pa.float64(), "bool": pa.bool_(), "str": pa.string(),
             "json": pa.string()}
    return pa.schema([(name, types[kind]) for name, kind in columns])


def _sha(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # not every platform can open a folder; the rename is still atomic
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".tmp-{path.name}-{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


class ResultStore:
    """A store folder opened for one run (see the module docstring).

    Parameters
    ----------
    path : path
        The folder; created if missing.
    kind : str
        ``"sweep"`` or ``"campaign"``.
    identity : dict
        What defines the run (JSON-serialisable).  A stored run with another
        identity is refused unless ``restart``.
    columns : sequence of (name, kind)
    n_points : int
    base_sha256 : str, optional
        Hash of the base problem file; a changed base is refused unless ``restart``.
    base_path : str, optional
        Shown in the error message.
    restart : bool
        Delete the stored results (only the store's own files) and start again.

    Raises
    ------
    ValidationError
        The folder holds a different run, the base file changed, or the
        folder is not empty and is not a store.
    LqgfError
        Another run is writing to the folder.
    MissingDependencyError
        pyarrow is not installed (extra ``sweep``).
    """

    def __init__(self, path, *, kind: str, identity: dict, columns: Sequence[tuple[str, str]],
                 n_points: int, base_sha256: str | None = None, base_path: str | None = None,
                 restart: bool = False) -> None:
        self._pa, self._pq = _pyarrow()
        self.path = Path(path)
        self.columns = tuple((str(n), str(k)) for n, k in columns)
        self.schema = arrow_schema(self.columns)
        self.n_points = int(n_points)
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ValidationError(f"--out {self.path}: cannot create the folder ({exc.strerror or exc})") from None
        self._lock_fh = self._lock()
        manifest = {
            "format": FORMAT, "kind": kind, "identity": identity, "identity_sha256": _sha(identity),
            "base_sha256": base_sha256, "base_path": base_path, "columns": [list(c) for c in self.columns],
            "n_points": self.n_points,
        }
        try:
            self._open(manifest, restart)
        except BaseException:
            self.close()
            raise
        self._seq = max((self._seq_of(p) for p in self.parts()), default=0)

    # ------------------------------------------------------------------ opening
    def _lock(self):
        key = str(self.path.resolve())
        if key in _HELD:  # POSIX locks do not exclude the process that holds them
            raise LqgfError(f"{self.path}: another lqgf run is writing to this folder; "
                            "wait for it to finish or choose another --out")
        fh = open(self.path / LOCK, "a+")
        try:
            import fcntl
        except ImportError:  # no advisory locks on this platform: one writer is the user's duty
            _HELD.add(key)
            self._key = key
            return fh
        try:
            # a POSIX record lock belongs to this process alone: forked worker processes do not
            # inherit it, so it is released the moment this process dies, whatever its workers do
            fcntl.lockf(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            raise LqgfError(f"{self.path}: another lqgf run is writing to this folder; "
                            "wait for it to finish or choose another --out") from None
        _HELD.add(key)
        self._key = key
        return fh

    def _open(self, manifest: dict, restart: bool) -> None:
        mpath = self.path / MANIFEST
        for tmp in self.path.glob(".tmp-*"):
            tmp.unlink(missing_ok=True)  # left by a run killed mid-write; we hold the lock
        if not mpath.exists():
            foreign = [p.name for p in self.path.iterdir() if p.name != LOCK]
            if foreign:
                raise ValidationError(
                    f"{self.path}: the folder is not empty and holds no lqgf results (no {MANIFEST}); "
                    f"choose a new or empty folder (found {', '.join(sorted(foreign)[:3])}"
                    f"{', ...' if len(foreign) > 3 else ''})")
            self._write_manifest(manifest)
            return
        try:
            old = json.loads(mpath.read_text())
        except (OSError, ValueError) as exc:
            raise ValidationError(f"{mpath}: unreadable manifest ({exc}); use --restart to start again") from None
        stored = len(self.parts())
        if restart:
            for p in self.parts():
                p.unlink()
            self._write_manifest(manifest)
            return
        why = None
        if old.get("format") != FORMAT or old.get("kind") != manifest["kind"]:
            why = f"it holds {old.get('kind', 'unknown')} results in format {old.get('format')!r}"
        elif old.get("identity_sha256") != manifest["identity_sha256"]:
            why = "the spec changed since they were computed"
        elif old.get("base_sha256") != manifest["base_sha256"]:
            why = (f"the base problem file {manifest['base_path'] or ''} changed since they were computed "
                   f"(sha256 {str(old.get('base_sha256'))[:12]}... then, {str(manifest['base_sha256'])[:12]}... now)")
        elif old.get("columns") != manifest["columns"]:
            why = "the result columns differ (another lqgf-opt version wrote them)"
        if why:
            raise ValidationError(
                f"{self.path}: refusing to resume: {why}. Pass --restart to discard the "
                f"{stored} stored result file(s) and start again, or choose another --out")

    def _write_manifest(self, manifest: dict) -> None:
        from .. import __version__

        out = dict(manifest, created=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                   lqgf_version=__version__)
        _write_atomic(self.path / MANIFEST, (json.dumps(out, indent=1) + "\n").encode())

    # ------------------------------------------------------------------ reading
    def parts(self) -> list[Path]:
        """The part files, in write order."""
        return sorted((p for p in self.path.iterdir() if _PART.match(p.name)), key=self._seq_of)

    @staticmethod
    def _seq_of(p: Path) -> int:
        return int(_PART.match(p.name).group(1))

    def done(self) -> np.ndarray:
        """Sorted unique indices of the points stored so far."""
        got = [self._pq.read_table(p, columns=["point"]).column("point").to_numpy() for p in self.parts()]
        if not got:
            return np.zeros(0, dtype=np.int64)
        return np.unique(np.concatenate(got).astype(np.int64))

    def pending(self) -> np.ndarray:
        """Indices of the points not stored yet, in order."""
        mask = np.ones(self.n_points, dtype=bool)
        done = self.done()
        mask[done[(done >= 0) & (done < self.n_points)]] = False
        return np.flatnonzero(mask)

    # ------------------------------------------------------------------ writing
    def write(self, rows: Sequence[dict]) -> Path | None:
        """Append rows as one new part file, atomically; returns its path."""
        if not rows:
            return None
        table = self._pa.Table.from_pylist(list(rows), schema=self.schema)
        self._seq += 1
        final = self.path / f"part-{self._seq:06d}.parquet"
        tmp = self.path / f".tmp-{final.name}"
        with open(tmp, "wb") as fh:
            self._pq.write_table(table, fh, compression="zstd")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, final)
        _fsync_dir(self.path)
        return final

    def read(self, columns: Sequence[str] | None = None):
        """The stored rows as a pyarrow Table, sorted by point (see :func:`read_results`)."""
        return read_results(self.path, columns)

    def close(self) -> None:
        fh, self._lock_fh = getattr(self, "_lock_fh", None), None
        if fh is not None:
            fh.close()
            _HELD.discard(getattr(self, "_key", None))

    def __enter__(self) -> "ResultStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_results(path, columns: Sequence[str] | None = None):
    """The results stored in a folder, as a pyarrow Table sorted by ``point``.

    Parameters
    ----------
    path : path
        A sweep's ``--out`` folder (a campaign's results are in ``DIR/results``).
    columns : sequence of str, optional
        Read only these columns (``point`` is always read).

    Returns
    -------
    pyarrow.Table
        ``.to_pandas()`` gives a DataFrame (needs pandas).

    Raises
    ------
    ValidationError
        The folder holds no lqgf results.

    Examples
    --------
    >>> table = read_results("sweep-out")  # doctest: +SKIP
    >>> df = table.to_pandas()             # doctest: +SKIP
    """
    pa, pq = _pyarrow()
    path = Path(path)
    mpath = path / MANIFEST
    if not mpath.is_file():
        raise ValidationError(f"{path}: no lqgf results here (no {MANIFEST})")
    manifest = json.loads(mpath.read_text())
    cols = [tuple(c) for c in manifest["columns"]]
    if columns is not None:
        known = {name for name, _ in cols}
        unknown = [c for c in columns if c not in known]
        if unknown:
            raise ValidationError(f"{path}: no column(s) {unknown}; the columns are {sorted(known)}")
        want = {"point", *columns}
        cols = [c for c in cols if c[0] in want]
    schema = arrow_schema(cols)
    parts = sorted(p for p in path.iterdir() if _PART.match(p.name))
    if not parts:
        return schema.empty_table()
    table = pa.concat_tables([pq.read_table(p, schema=schema, columns=schema.names) for p in parts])
    return table.sort_by("point")
