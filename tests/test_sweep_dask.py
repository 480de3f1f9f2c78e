"""Sweeps on a real Dask cluster (LocalCluster, two worker processes on 127.0.0.1)."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")
distributed = pytest.importorskip("distributed")

from lqgf_opt.sweep import read_results, run_sweep  # noqa: E402

from conftest import EXAMPLES  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    cl = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=":0", silence_logs=40, death_timeout=30)
    try:
        yield cl
    finally:
        cl.close(timeout=30)


def write_spec(folder: Path, grid: dict, **extra) -> Path:
    (folder / "robot.json").write_text((EXAMPLES / "robot.json").read_text())
    path = folder / "spec.json"
    path.write_text(json.dumps({"problem": "robot.json", "grid": grid, **extra}))
    return path


def test_dask_results_are_bit_identical_to_local(cluster, tmp_path):
    spec = write_spec(tmp_path, {"forecast.gamma": [0.0, 0.3, 0.6, 1.0], "forecast.H": [1, 4]},
                      compute=["solve", "simulate"], seeds=[0, 1], simulate={"samples": 600})
    local = run_sweep(spec, tmp_path / "local", workers=2, progress=False)
    dask = run_sweep(spec, tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False)
    assert dask.executor == "dask" and dask.workers == 2 and local.executor == "local"
    a, b = read_results(tmp_path / "local"), read_results(tmp_path / "dask")
    assert a.num_rows == b.num_rows == 16
    assert set(a.column("status").to_pylist()) == {"ok"}
    # every column but the timing, bit for bit (Table.equals compares values exactly)
    assert a.drop(["seconds"]).equals(b.drop(["seconds"]))
    # the seeds changed the Monte Carlo, not the exact cost
    rows = b.to_pylist()
    assert rows[0]["cost_total"] == rows[1]["cost_total"] and rows[0]["mc_mean"] != rows[1]["mc_mean"]


def test_worker_killed_mid_sweep_loses_nothing(cluster, tmp_path):
    grid = {"forecast.gamma": [round(0.05 * i, 2) for i in range(20)], "forecast.H": [1, 3]}
    spec = write_spec(tmp_path, grid, compute=["solve", "simulate"], simulate={"samples": 1000})
    client = distributed.Client(cluster.scheduler_address, set_as_default=False)
    try:
        pids = client.run(os.getpid)
    finally:
        client.close()
    killed = []

    def kill_one(done: int) -> None:
        if not killed and done >= 10:
            pid = sorted(pids.values())[0]
            os.kill(pid, signal.SIGKILL)  # the worker process; its nanny starts a new one
            killed.append(pid)

    summary = run_sweep(spec, tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False,
                        on_rows=kill_one)
    assert killed and summary.errors == 0
    t = read_results(tmp_path / "dask")
    assert t.num_rows == 40 and np.array_equal(t.column("point").to_numpy(), np.arange(40))
    assert set(t.column("status").to_pylist()) == {"ok"}
    ref = run_sweep(spec, tmp_path / "ref", workers=2, progress=False)
    assert ref.computed == 40
    assert read_results(tmp_path / "ref").drop(["seconds"]).equals(t.drop(["seconds"]))
    # the nanny replaced the killed worker
    client = distributed.Client(cluster.scheduler_address, set_as_default=False)
    try:
        client.wait_for_workers(2, timeout=60)
        assert killed[0] not in client.run(os.getpid).values()
    finally:
        client.close()


def test_unreachable_scheduler_is_a_clean_error(tmp_path, capsys):
    from lqgf_opt.cli import main

    spec = write_spec(tmp_path, {"forecast.H": [1]})
    rc = main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--scheduler", "tcp://127.0.0.1:9",
               "--no-progress"])
    assert rc == 2 and "cannot connect to a Dask scheduler" in capsys.readouterr().err
