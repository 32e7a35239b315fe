"""Where the runs of a generation or a batch are scored: this process, local worker processes,
or the workers of a Dask ``distributed`` scheduler.

Every executor has one method, :meth:`Executor.score`: a list of
:class:`penps_sim.tuning.evaluation.Task` in, the list of their
:class:`~penps_sim.tuning.evaluation.Outcome` out, in the same order. The tasks are cut into
batches (one call of :func:`penps_sim.tuning.evaluation.score_batch` each) so the per-task
overhead of a process pool or of Dask is paid once per batch, not once per run: a 10 s full-loop
run takes 10-40 ms, a Dask task round trip a few ms. Results depend only on the tasks, never
on which worker ran them or in which order, so every executor and worker count gives the same
numbers.

- :class:`InProcess` (``--workers 1``): no pool, the runs happen here.
- :class:`LocalPool` (``--workers N``, default every core): a ``concurrent.futures`` process
  pool started with ``spawn`` (fresh interpreters, so no numba state is forked), each worker
  warmed up once; a worker that dies makes the pool broken, and the batches in flight are run
  again on a fresh pool.
- :class:`DaskExecutor` (``--scheduler ADDRESS``): a ``distributed.Client``; Dask reruns the
  tasks of a lost worker on the others itself (the tasks are pure functions of their input).
"""

from __future__ import annotations

import math
import os
import sys
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any

from penps_sim.tuning.evaluation import Outcome, Task, score_batch, warm

#: Batches per worker and call at least: more batches balance uneven runs, fewer cut overhead.
BATCHES_PER_WORKER = 2
#: Seconds to connect to a Dask scheduler and for a first worker to join (``--timeout``).
DEFAULT_TIMEOUT = 5.0
#: Local workers per core at most: more would only wait for a core (and a huge ``--workers``
#: would spawn processes without end).
WORKERS_PER_CORE = 2
#: Runs per batch at most: a batch of 4 runs (40-160 ms) pays a task's overhead (1-2 ms on
#: Dask) a few percent at most, and small batches let a busy machine's fast workers take more
#: of them (measured by ``penps sim bench-tune``: on a loaded machine one task per run beat
#: one batch per worker and half generation).
MOST_PER_BATCH = 4


class ExecutorError(ValueError):
    """An executor that cannot be set up (a clear one-line message)."""


def batches(tasks: Sequence[Task], n_batches: int) -> list[list[Task]]:
    """``tasks`` in consecutive batches of (nearly) equal size: ``n_batches`` of them, or more
    where that would put more than :data:`MOST_PER_BATCH` runs into one."""
    n = len(tasks)
    k = max(1, min(max(n_batches, math.ceil(n / MOST_PER_BATCH)), n))
    size = math.ceil(n / k) if n else 0
    return [list(tasks[i : i + size]) for i in range(0, n, size)] if n else []


def _warm_worker(inners: Sequence[str]) -> int:
    for name in inners:
        warm(name)
    return os.getpid()


class Executor(ABC):
    """Scores task lists; ``workers`` is how many run at once, ``name`` how reports call it."""

    name = "executor"
    workers = 1

    @abstractmethod
    def score(self, tasks: Sequence[Task]) -> list[Outcome]:
        """The outcome of every task, in the tasks' order."""

    def warm(self, inners: Sequence[str]) -> None:  # noqa: B027 - by default nothing to warm
        """Compile the loops for ``inners`` on every worker (so timings exclude compilation)."""

    def close(self) -> None:  # noqa: B027 - by default nothing to close
        pass

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def describe(self) -> str:
        return f"{self.name} ({self.workers} worker{'s' if self.workers != 1 else ''})"


class InProcess(Executor):
    """Runs every task in this process, one after the other."""

    name = "local"

    def score(self, tasks: Sequence[Task]) -> list[Outcome]:
        return score_batch(list(tasks))

    def warm(self, inners: Sequence[str]) -> None:  # noqa: B027 - by default nothing to warm
        _warm_worker(inners)


class LocalPool(Executor):
    """A pool of ``workers`` local processes."""

    name = "local"

    def __init__(self, workers: int):
        self.workers = int(workers)
        self._pool: Any = None

    def _get_pool(self) -> Any:
        if self._pool is None:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            ctx = multiprocessing.get_context("spawn")
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx)
        return self._pool

    def warm(self, inners: Sequence[str]) -> None:  # noqa: B027 - by default nothing to warm
        pool = self._get_pool()
        futures = [pool.submit(_warm_worker, list(inners)) for _ in range(self.workers)]
        for f in futures:
            f.result()

    def score(self, tasks: Sequence[Task]) -> list[Outcome]:
        from concurrent.futures.process import BrokenProcessPool

        parts = batches(tasks, self.workers * BATCHES_PER_WORKER)
        for attempt in range(3):
            pool = self._get_pool()
            try:
                futures = [pool.submit(score_batch, part) for part in parts]
                out: list[Outcome] = []
                for f in futures:
                    out.extend(f.result())
                return out
            except BrokenProcessPool:
                # A worker died (killed, out of memory): the batches in flight are lost; the
                # tasks are pure, so a fresh pool reruns them with the same results.
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = None
                if attempt == 2:
                    raise RuntimeError("local worker processes keep dying") from None
        raise AssertionError("unreachable")

    def close(self) -> None:  # noqa: B027 - by default nothing to close
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def _tcp_host_port(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of a ``tcp://`` or ``tls://`` scheduler address (a bare ``HOST:PORT``
    is TCP; Dask's default port 8786), None for another transport."""
    scheme, sep, loc = address.rpartition("://")
    if sep and scheme not in ("tcp", "tls"):
        return None
    if loc.startswith("["):  # [IPv6]:PORT
        host, _, rest = loc[1:].partition("]")
        port = rest.removeprefix(":")
    else:
        host, colon, port = loc.rpartition(":")
        if not colon:
            host, port = loc, ""
    try:
        number = int(port) if port else 8786
    except ValueError:
        raise ExecutorError(f"--scheduler {address}: {port!r} is not a port number") from None
    if not host or not 0 < number < 65536:
        raise ExecutorError(f"--scheduler {address}: expected tcp://HOST:PORT")
    return host, number


def _probe(address: str, timeout: float) -> None:
    """Fail at once, with one line, where no scheduler can be listening: a TCP connection to
    the address is refused, times out, or its host is unknown (Dask itself retries a refused
    connection until its timeout). Needs no Dask, so it runs before importing it."""
    import socket

    where = _tcp_host_port(address)
    if where is None:
        return
    why = None
    try:
        socket.create_connection(where, timeout=timeout).close()
    except ConnectionRefusedError:
        why = "nothing is listening there (connection refused)"
    except socket.gaierror:
        why = f"unknown host {where[0]}"
    except TimeoutError:
        why = f"no answer in {timeout:g} s (more time: --timeout SECONDS)"
    except OSError as exc:
        why = exc.strerror or str(exc)
    if why is not None:
        raise ExecutorError(f"--scheduler {address}: cannot connect: {why}")


def _ask_identity(address: str, timeout: float) -> None:
    """Ask a plain-TCP scheduler who it is, within ``timeout``: a listener that accepts but
    never answers (another service's port) would make ``distributed.Client`` wait forever."""
    import asyncio

    from distributed.comm import connect

    if not address.startswith("tcp://") and "://" in address:
        return  # TLS and other transports need their own settings: Client checks them
    try:
        asyncio.get_running_loop()
        return  # inside an event loop: asyncio.run is not allowed here
    except RuntimeError:
        pass

    async def identity() -> Any:
        comm = await connect(address, timeout=timeout)
        try:
            await comm.write({"op": "identity"})
            return await comm.read()
        finally:
            comm.abort()

    try:
        answer = asyncio.run(asyncio.wait_for(identity(), timeout))
    except TimeoutError:
        why = f"no Dask scheduler answered in {timeout:g} s (more time: --timeout SECONDS)"
        raise ExecutorError(f"--scheduler {address}: cannot connect: {why}") from None
    except OSError as exc:
        raise ExecutorError(f"--scheduler {address}: cannot connect: {exc}") from None
    if not isinstance(answer, dict) or answer.get("type") != "Scheduler":
        raise ExecutorError(f"--scheduler {address}: answers, but is not a Dask scheduler")


def _have_distributed() -> bool:
    import importlib.util

    if "distributed" in sys.modules:
        return sys.modules["distributed"] is not None
    return importlib.util.find_spec("distributed") is not None


class DaskExecutor(Executor):
    """The workers of a running Dask ``distributed`` scheduler at ``address``; ``timeout`` (s)
    bounds the connection and the wait for a first worker."""

    name = "dask"

    def __init__(self, address: str, timeout: float = DEFAULT_TIMEOUT):
        if not _have_distributed():
            raise ExecutorError(
                "--scheduler needs Dask's distributed package: pip install 'penps[dask]'"
            )
        _probe(address, timeout)  # before importing distributed (seconds on a busy machine)
        try:
            from distributed import Client
        except ImportError as exc:  # installed, but broken
            raise ExecutorError(f"--scheduler: cannot import distributed: {exc}") from None
        _ask_identity(address, timeout)
        try:
            self.client = Client(address, timeout=timeout)
        except (OSError, TimeoutError) as exc:
            raise ExecutorError(f"--scheduler {address}: cannot connect: {exc}") from None
        self.address = address
        self.workers = max(1, len(self.client.scheduler_info().get("workers", {})))
        if not self.client.scheduler_info().get("workers"):
            try:
                self.client.wait_for_workers(1, timeout=timeout)
            except TimeoutError:
                self.client.close()
                raise ExecutorError(
                    f"--scheduler {address}: no workers joined in {timeout:g} s "
                    "(more time: --timeout SECONDS)"
                ) from None
            self.workers = len(self.client.scheduler_info()["workers"])

    def warm(self, inners: Sequence[str]) -> None:  # noqa: B027 - by default nothing to warm
        self.client.run(_warm_worker, list(inners))

    def score(self, tasks: Sequence[Task]) -> list[Outcome]:
        self.workers = max(1, len(self.client.scheduler_info().get("workers", {})))
        parts = batches(tasks, self.workers * BATCHES_PER_WORKER)
        # pure=False: the same batch sent twice (a resumed run) is computed, not looked up.
        futures = self.client.map(score_batch, parts, pure=False)
        out: list[Outcome] = []
        for result in self.client.gather(futures):
            out.extend(result)
        return out

    def close(self) -> None:  # noqa: B027 - by default nothing to close
        self.client.close()

    def describe(self) -> str:
        return f"dask at {self.address} ({self.workers} workers)"


def usable_cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


def make_executor(
    workers: int | None = None,
    scheduler: str | None = None,
    most: int | None = None,
    who: str = "penps sim",
    timeout: float | None = None,
) -> Executor:
    """The executor of ``--workers``/``--scheduler`` (default: a local pool on every core);
    ``timeout`` (``--timeout``, s) is the scheduler's (default :data:`DEFAULT_TIMEOUT`).

    Local workers are capped at what can be busy: ``most`` runs at a time (a generation, the
    runs left), and :data:`WORKERS_PER_CORE` per core; a ``--workers`` above the cap says so
    on stderr (``who`` names the command) and gets the cap, so no request spawns more."""
    if scheduler is not None:
        if workers is not None:
            raise ExecutorError("--workers and --scheduler exclude each other")
        return DaskExecutor(scheduler, DEFAULT_TIMEOUT if timeout is None else timeout)
    if timeout is not None:
        raise ExecutorError("--timeout needs --scheduler")
    cores = usable_cores()
    n = cores if workers is None else int(workers)
    if n < 1:
        raise ExecutorError(f"--workers must be at least 1, got {n}")
    cap = min(cores * WORKERS_PER_CORE, max(1, most) if most is not None else n)
    if n > cap:
        if workers is not None:
            busy = f"{most} run{'s' if most != 1 else ''} at a time, " if most is not None else ""
            plural = "s" if cores != 1 else ""
            print(f"{who}: --workers {workers}: using {cap} ({busy}{cores} core{plural})",
                  file=sys.stderr)  # fmt: skip
        n = cap
    return InProcess() if n == 1 else LocalPool(n)
