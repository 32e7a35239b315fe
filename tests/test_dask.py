"""Tuning on Dask: a LocalCluster, and ``dask scheduler`` / ``dask worker`` processes on
127.0.0.1 (one of them killed mid-run), each giving the same result as the local executor."""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from penps_sim.cli.main import main

distributed = pytest.importorskip("distributed")

#: A small search: the incremental PID with a poor gain on a 2 s circle.
ARGS = ["--trajectory", "circle", "--T", "2", "--inner", "pid", "--inner-param", "K=0.002",
        "--tune", "K=0.001:0.2:log", "--tune", "loop.gain_v=200:3000:log",
        "--seed", "5"]  # fmt: skip
WORKER_ENV = {"PYTHONUNBUFFERED": "1", "DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED": "False"}
KEYS = ("best", "best_ISE", "default_ISE", "evaluations", "generations")


def tune(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:
    code = main(["tune", *ARGS, *argv, "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    return json.loads(out)


def local(budget: int, *extra: str) -> dict:
    """The result of the same search on this process alone."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        argv = ["tune", *ARGS, *extra, "--budget", str(budget), "--workers", "1", "--json"]
        assert main(argv) == 0
    return json.loads(buf.getvalue())


@pytest.fixture(scope="module")
def local_result() -> dict:
    return local(18)


def test_local_cluster_gives_the_local_result(
    capsys: pytest.CaptureFixture[str], local_result: dict
) -> None:
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      host="127.0.0.1", dashboard_address=None) as cluster:  # fmt: skip
        doc = tune(capsys, "--budget", "18", "--scheduler", cluster.scheduler_address)
    assert doc["executor"] == "dask" and doc["workers"] == 2
    for key in KEYS:
        assert doc[key] == local_result[key]


def test_no_scheduler_is_a_clear_error() -> None:
    from penps_sim.tuning.executors import DaskExecutor, ExecutorError

    with pytest.raises(ExecutorError, match=r"--scheduler tcp://127.0.0.1:9: cannot connect"):
        DaskExecutor("tcp://127.0.0.1:9", timeout=1.0)


def _dask_cli() -> list[str]:
    exe = shutil.which("dask", path=os.path.dirname(sys.executable)) or shutil.which("dask")
    if exe is None:
        pytest.skip("the dask command is not installed")
    return [exe]


class Cluster:
    """``dask scheduler`` and workers as subprocesses on 127.0.0.1, torn down at the end."""

    def __init__(self, folder: Path, workers: int):
        self.folder = folder
        self.procs: list[subprocess.Popen[bytes]] = []
        self.workers: list[subprocess.Popen[bytes]] = []
        sched_file = folder / "scheduler.json"
        self._start(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                     "--scheduler-file", str(sched_file)], "scheduler")  # fmt: skip
        deadline = time.monotonic() + 60
        while not sched_file.exists():
            if time.monotonic() > deadline:
                raise TimeoutError("dask scheduler did not start")
            time.sleep(0.1)
        time.sleep(0.2)
        self.address = json.loads(sched_file.read_text())["address"]
        for i in range(workers):
            self.workers.append(self._worker(i))
        self.wait_for(workers)

    def _worker(self, i: int) -> subprocess.Popen[bytes]:
        return self._start(
            ["worker", self.address, "--nthreads", "1", "--no-nanny", "--host", "127.0.0.1",
             "--no-dashboard", "--death-timeout", "60", "--name", f"w{i}"],
            f"worker{i}",
        )  # fmt: skip

    def wait_for(self, workers: int) -> None:
        from distributed import Client

        with Client(self.address, timeout=60) as c:
            c.wait_for_workers(workers, timeout=60)

    def replace(self, i: int) -> None:
        """Start worker ``i`` again (after a test killed it), so the module's later tests
        find the whole cluster whatever order they run in."""
        if self.workers[i].poll() is None:
            return
        self.workers[i] = self._worker(i)
        self.wait_for(len(self.workers))

    def _start(self, args: list[str], log: str) -> subprocess.Popen[bytes]:
        out = open(self.folder / f"{log}.log", "wb")  # noqa: SIM115 - closed with the process
        proc = subprocess.Popen([*_dask_cli(), *args], stdout=out, stderr=subprocess.STDOUT,
                                env={**os.environ, **WORKER_ENV})  # fmt: skip
        self.procs.append(proc)
        return proc

    def close(self) -> None:
        # The test's own processes: killed outright (a graceful Dask shutdown takes seconds).
        for p in self.procs:
            if p.poll() is None:
                p.kill()
        for p in self.procs:
            p.wait(timeout=20)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    c = Cluster(tmp_path_factory.mktemp("dask"), workers=2)
    try:
        yield c
    finally:
        c.close()


def test_dask_processes_give_the_local_result(
    capsys: pytest.CaptureFixture[str], cluster: Cluster, local_result: dict
) -> None:
    doc = tune(capsys, "--budget", "18", "--scheduler", cluster.address)
    assert doc["workers"] == 2
    for key in KEYS:
        assert doc[key] == local_result[key]


def test_a_killed_worker_changes_nothing(cluster: Cluster, tmp_path: Path) -> None:
    # 20 generations of 6 s runs: the kill lands while the search is running (checked below)
    budget = 120
    longer = ("--T", "6")
    want = local(budget, *longer)
    folder = tmp_path / "state"
    proc = subprocess.Popen(
        [sys.executable, "-m", "penps_sim", "tune", *ARGS, *longer, "--budget", str(budget),
         "--scheduler", cluster.address, "--out", str(folder), "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not (folder / "state.json").exists() and proc.poll() is None:
            assert time.monotonic() < deadline, "no generation finished in time"
            time.sleep(0.02)
        victim = cluster.workers[0]
        victim.send_signal(signal.SIGKILL)
        victim.wait(timeout=20)
        at_kill = json.loads((folder / "state.json").read_text())
        assert not at_kill["finished"], "the search ended before the worker was killed"
        out, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
        cluster.replace(0)
    assert proc.returncode == 0, err.decode()
    got = json.loads(out)
    state = json.loads((folder / "state.json").read_text())
    assert state["finished"] and state["evaluations"] == budget
    for key in KEYS:
        assert got[key] == want[key]


def _closed_port() -> int:
    """A port on 127.0.0.1 that nothing listens on (bound, then released)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _tune_error(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[str, float]:
    t0 = time.monotonic()
    code = main(["tune", *ARGS, "--budget", "6", *argv])
    elapsed = time.monotonic() - t0
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    return err, elapsed


def test_a_closed_port_fails_at_once(capsys: pytest.CaptureFixture[str]) -> None:
    err, _ = _tune_error(capsys, "--timeout", "1")  # the commands imported: time the rest
    assert "--timeout needs --scheduler" in err
    address = f"tcp://127.0.0.1:{_closed_port()}"
    err, elapsed = _tune_error(capsys, "--scheduler", address)
    assert f"--scheduler {address}: cannot connect: nothing is listening there" in err
    assert elapsed < 2.0  # not the scheduler's timeout (5 s) nor Dask's (10 s)


def test_timeout_bounds_a_scheduler_that_does_not_answer(
    capsys: pytest.CaptureFixture[str],
) -> None:
    import socket

    with socket.socket() as silent:  # accepts connections (the kernel does), never answers
        silent.bind(("127.0.0.1", 0))
        silent.listen(8)
        address = f"tcp://127.0.0.1:{silent.getsockname()[1]}"
        err, elapsed = _tune_error(capsys, "--scheduler", address, "--timeout", "1")
    assert f"--scheduler {address}: cannot connect: no Dask scheduler answered in 1 s" in err
    assert 0.9 < elapsed < 4.0  # Dask's own Client waits forever here
    err, _ = _tune_error(capsys, "--scheduler", "tcp://127.0.0.1:99999")
    assert "--scheduler tcp://127.0.0.1:99999: expected tcp://HOST:PORT" in err
