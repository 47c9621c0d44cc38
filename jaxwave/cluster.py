"""Sweeps on a Dask cluster: each unit of work of a sweep (the pulses of one
kind at a few amplitudes on one packing; one pulse on CPU workers) is one
task, and the client writes each task's rows as it finishes.

Workers compute and return rows; only the client touches the table. Each
packing travels once, as a task of its own that every pulse task on it
depends on, so a worker lost mid-task (killed, out of memory, node gone)
costs only its running task: the scheduler reruns it, and the packing's
task if it held the only copy, on another worker. A task that raises stops
the sweep with its error, the pulse named, before its rows are written. A
scheduler lost mid-sweep stops it with a :class:`SchedulerLost`: the rows
written so far stay in the table.

Workers import :mod:`jaxwave` when they unpack their first task (this
module's functions), which turns on its persistent compilation cache
(:mod:`jaxwave.compile_cache`): workers sharing a cache directory compile
each program once. ``distributed`` (the ``dask`` extra) is imported only
here, and only when a cluster is used.
"""

from __future__ import annotations

import contextlib
import logging
import socket
from collections import Counter

NEEDS_DASK = "running on a Dask cluster needs distributed, the dask extra: pip install 'jaxwave[dask]'"
SCHEDULER_PORT = 8786      # a Dask scheduler's default port


def distributed_module():
    """``distributed``, or a one-line ``ModuleNotFoundError`` naming the extra."""
    try:
        import distributed
    except ModuleNotFoundError as err:
        raise ModuleNotFoundError(NEEDS_DASK, name="distributed") from err
    return distributed


def check_client(client):
    """Refuse a ``client`` that is not a ``distributed.Client`` (before any work)."""
    distributed = distributed_module()
    if not isinstance(client, distributed.Client):
        raise ValueError(f"client must be a distributed.Client (or None: in-process), got {type(client).__name__}")


@contextlib.contextmanager
def connect(scheduler: str | None = None, workers: int | None = None):
    """A ``distributed.Client`` of the scheduler at ``scheduler``
    (``tcp://HOST:PORT``; a port that refuses the connection fails at once,
    :func:`check_listening`), or of a ``LocalCluster`` of ``workers`` worker
    processes with one thread each; closed (the cluster too) on exit. A
    client whose scheduler was lost closes without distributed's logged
    tracebacks of its reconnection (:class:`SchedulerLost` says it)."""
    distributed = distributed_module()
    if (scheduler is None) == (workers is None):
        raise ValueError("give one of scheduler (an address, tcp://HOST:PORT) and workers (a count >= 1)")
    if scheduler is not None:
        check_listening(scheduler)
        client = distributed.Client(scheduler)
        try:
            yield client
        finally:
            if client.status != "running":    # the scheduler was lost: its reconnect's tracebacks say no more
                logging.getLogger("distributed.client").setLevel(logging.CRITICAL)
            client.close()
        return
    with distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True) as cluster, \
            distributed.Client(cluster) as client:
        yield client


def check_listening(scheduler: str):
    """Refuse at once (``ConnectionRefusedError``) a ``tcp://HOST:PORT``
    scheduler address whose port refuses connections (a client would retry
    it until its timeout, 30 s); other addresses are left to the client."""
    from distributed.comm import parse_address, parse_host_port
    protocol, location = parse_address(scheduler)
    if protocol != "tcp":
        return
    host, port = parse_host_port(location, SCHEDULER_PORT)
    try:
        socket.create_connection((host, port), timeout=5).close()
    except ConnectionRefusedError:
        raise ConnectionRefusedError(f"no Dask scheduler at {scheduler}: port {port} of {host} refused the "
                                     "connection (start one with `dask scheduler`, or check the address)") from None
    except OSError:     # unreachable or slow: the client's own timeout decides
        return


class SchedulerLost(RuntimeError):
    """The client lost its scheduler mid-sweep; ``address``: the scheduler's;
    ``finished``: the pulses whose rows were written before."""

    def __init__(self, address: str, finished: int):
        super().__init__(f"lost the Dask scheduler {address} mid-sweep, after {finished} pulse(s) finished: their "
                         "rows are in the table (if any); run the sweep again to resume")
        self.address, self.finished = address, finished


def worker_backends(client) -> set[str]:
    """The jax backends ("cpu", "gpu", ...) of the workers connected now."""
    return set(client.run(_backend).values())


def _backend() -> str:
    import jax
    return jax.default_backend()


class PulseFailed(RuntimeError):
    """A task's error, sent back from its worker: the pulse, the error's type
    and message, and whether it was an input error (a ``ValueError``)."""

    def __init__(self, pulse: str, kind: str, message: str, input_error: bool):
        super().__init__(f"{pulse}: {message}" if input_error else f"{pulse}: {kind}: {message}")
        self.pulse, self.kind, self.message, self.input_error = pulse, kind, message, input_error

    def __reduce__(self):
        return type(self), (self.pulse, self.kind, self.message, self.input_error)

    def raised(self) -> Exception:
        """The error the client raises: a ``ValueError`` for input errors, else a ``RuntimeError``."""
        return (ValueError if self.input_error else RuntimeError)(str(self))


def _on_worker(run, unit, column):
    """``run(unit, column)`` on a worker: (its rows, the worker's name); an
    error comes back as a :class:`PulseFailed` naming the unit."""
    from distributed import get_worker
    try:
        rows = run(unit, column)
    except Exception as error:
        raise PulseFailed(unit.label(), type(error).__name__, str(error), isinstance(error, ValueError)) from None
    return rows, str(get_worker().name)


def _packing(column):
    """A packing, as the task that holds it on the cluster."""
    return column


def run_units(client, units, run, record, bar) -> Counter:
    """Each ``(unit, column)`` of ``units`` as the task ``run(unit, column)``
    (rows) on ``client``'s workers; ``record(unit, rows)`` on the client as
    each finishes, ``bar`` (tqdm) counting its pulses with each worker's
    share. The first task to fail cancels the rest and raises its error,
    the pulse named; a lost scheduler raises :class:`SchedulerLost`.
    Returns the pulses each worker ran."""
    distributed = distributed_module()
    address = client.scheduler.address
    packings, tasks = {}, {}
    for unit, column in units:
        if (unit.name, unit.member) not in packings:
            packings[unit.name, unit.member] = client.submit(_packing, column, pure=False)
        task = client.submit(_on_worker, run, unit, packings[unit.name, unit.member], pure=False)
        tasks[task] = unit
    shares = Counter()
    try:
        for task in distributed.as_completed(list(tasks)):
            unit = tasks[task]
            if task.status != "finished":
                if client.status != "running":
                    raise SchedulerLost(address, sum(shares.values()))
                raise _failure(task.exception(), unit)
            rows, worker = task.result()
            record(unit, rows)
            shares[worker] += len(unit.amplitudes)
            bar.set_postfix_str("by worker " + ", ".join(f"{w}: {n}" for w, n in sorted(shares.items())),
                                refresh=False)
            bar.update(len(unit.amplitudes))
    finally:
        if client.status == "running":
            client.cancel(list(tasks) + list(packings.values()))
    return shares


def _failure(error, unit) -> Exception:
    """The error a failed task's ``error`` (None: it was cancelled) raises on
    the client, naming ``unit``'s pulses."""
    if isinstance(error, PulseFailed):
        return error.raised()
    if error is None:
        return RuntimeError(f"{unit.label()}: its task was cancelled on the cluster")
    return RuntimeError(f"{unit.label()}: {type(error).__name__}: {error}")

