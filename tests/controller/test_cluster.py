"""The ensemble on Dask: the same numbers in-process, on a LocalCluster and on a scheduler and
workers started as separate processes on loopback; a killed worker costs a retry."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest

pytest.importorskip("distributed")

from navctl.controller.commands.cli import main
from navctl.controller.studies.cluster import connect
from navctl.controller.studies.ensemble import Condition, EnsembleSettings, simulate

ENV = os.environ | {"NUMBA_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
CONDITIONS = [Condition("onoff", 63.0, 20.0), Condition("mindev", 63.0, 12.0)]


def same(a, b) -> None:
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.arrived, y.arrived)
        np.testing.assert_array_equal(x.merit.steps, y.merit.steps)
        np.testing.assert_allclose(x.every_run.deviation_um, y.every_run.deviation_um,
                                   rtol=1e-12)
        np.testing.assert_allclose(x.every_run.energy_j_mm2, y.every_run.energy_j_mm2,
                                   rtol=1e-12)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for_workers(address: str, n: int, timeout_s: float = 60.0) -> None:
    import distributed

    with distributed.Client(address, timeout=timeout_s) as client:
        client.wait_for_workers(n, timeout=timeout_s)


@contextmanager
def scheduler_and_workers(n: int) -> Iterator[tuple[str, list[subprocess.Popen]]]:
    """A Dask scheduler and ``n`` workers (no nanny: a killed worker stays dead), each its
    own process, on loopback."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler",
                               "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        workers = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker",
                                     address, "--nthreads", "1", "--no-nanny",
                                     "--no-dashboard", "--host", "127.0.0.1"],
                                    env=ENV, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL) for _ in range(n)]
        procs += workers
        wait_for_workers(address, n)
        yield address, workers
    finally:
        # the workers are killed: a worker's graceful stop after a peer was killed sometimes
        # takes 20 s (seen, 1 run in 6; not looked into further), and they hold nothing to keep
        for p in procs[1:]:
            p.kill()
        procs[0].terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_same_seed_same_numbers_in_process_on_a_local_cluster_and_on_separate_processes():
    settings = EnsembleSettings(runs=100, max_duration_s=4000)
    here = simulate(CONDITIONS, settings, seed=6)
    with connect("local:2") as run:
        local = simulate(CONDITIONS, settings, seed=6, executor=run)
    same(here, local)
    with scheduler_and_workers(1) as (address, _), connect(address) as run:
        remote = simulate(CONDITIONS, settings, seed=6, executor=run)
    same(here, remote)


def test_a_killed_worker_costs_a_retry_not_the_job():
    settings = EnsembleSettings(runs=1600, max_duration_s=3000)  # 2 x 7 tasks
    here = simulate(CONDITIONS, settings, seed=9)
    with scheduler_and_workers(2) as (address, workers), connect(address) as run:
        killed: list[int] = []

        def kill_one(done: int, total: int) -> None:
            if not killed:  # after the first task: the other tasks are queued on both
                workers[0].send_signal(signal.SIGKILL)
                killed.append(done)

        remote = simulate(CONDITIONS, settings, seed=9, executor=run, progress=kill_one)
        assert killed and workers[0].wait(timeout=10) == -signal.SIGKILL
    same(here, remote)


def test_simulate_and_optimize_take_the_scheduler_flag(capsys, tmp_path):
    argv = ["simulate", "--strategy", "onoff", "--runs", "40", "--seed", "2", "--json"]
    assert main(argv) == 0
    here = json.loads(capsys.readouterr().out)
    assert main([*argv, "--scheduler", "local:1"]) == 0
    assert json.loads(capsys.readouterr().out) == here
    out = tmp_path / "p.json"
    opt = ["optimize", "--distance", "10", "--runs", "16", "--budget-s", "1", "--seed", "3",
           "--json"]
    assert main([*opt, "--out", str(out)]) == 0
    a = json.loads(capsys.readouterr().out)
    assert main([*opt, "--out", str(out), "--scheduler", "local:2"]) == 0
    b = json.loads(capsys.readouterr().out)
    for key in ("objective", "T_s", "D_um", "evaluations", "generations"):
        assert a[key] == b[key], key


@pytest.mark.parametrize("address, named", [
    ("local:0", "local:N"), ("local:x", "local:N"), ("udp://x", "tcp://HOST:PORT"),
    ("tcp://127.0.0.1:1", "no Dask scheduler"),
])
def test_a_bad_scheduler_is_one_line(capsys, monkeypatch, address, named):
    from navctl.controller.studies import cluster

    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 2.0)  # nothing listens on port 1
    start = time.monotonic()
    code = main(["simulate", "--strategy", "onoff", "--runs", "4", "--scheduler", address])
    err = capsys.readouterr().err
    assert code == 2 and named in err and len(err.strip().splitlines()) == 1, err
    assert time.monotonic() - start < 60
