"""Running sweep cases: one case under a time limit, the cases on a Dask client, progress.

Part of :mod:`ocp.sweep` (its public names are there).
"""

from __future__ import annotations

import ctypes
import logging
import math
import os
import socket
import sys
import threading
import time
from collections.abc import Callable

import numpy as np

__all__ = ["BLAS_ENV", "RUNNER_COLUMNS", "SCALARS", "STATUSES", "CaseTimeout", "SweepProgress",
           "execute", "local_cluster", "run_distributed"]

log = logging.getLogger(__name__)

#: A case's status: ran and passed the criterion, ran and failed it, raised, ran too long.
STATUSES = ("ok", "failed", "error", "timeout")
#: Columns the runner adds; ``elapsed_s``, ``cpu_s`` and ``worker`` differ from run to run.
RUNNER_COLUMNS = ("case_id", "status", "reason", "elapsed_s", "cpu_s", "worker")
#: The workers' environment: one BLAS thread each (the workers are the parallelism).
BLAS_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

SCALARS = (str, int, float, bool, type(None))


class CaseTimeout(Exception):
    """Raised inside a case that exceeds its time limit."""



def _raise_in(thread_id: int, exc) -> None:
    # An asynchronous exception reaches the thread at its next Python bytecode, so a case is
    # stopped between solver calls, never inside one (a single C call runs to its end).
    ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(thread_id),
                                               ctypes.py_object(exc) if exc else None)


def _split_row(row: dict) -> tuple[dict, dict]:
    if not isinstance(row, dict):
        raise TypeError(f"the case function returned {type(row).__name__}, not a dict")
    scalars, arrays = {}, {}
    for k, v in row.items():
        if k in RUNNER_COLUMNS:
            raise ValueError(f"row key {k!r} is the runner's; rename it")
        if isinstance(v, np.ndarray) and v.ndim > 0:
            if v.dtype.kind not in "biuf":
                raise TypeError(f"row array {k!r} has dtype {v.dtype}; arrays are numeric")
            arrays[k] = v.astype(float)
        elif isinstance(v, np.generic):
            scalars[k] = v.item()
        elif isinstance(v, SCALARS):
            scalars[k] = v
        else:
            raise TypeError(f"row value {k!r} is a {type(v).__name__}; a row holds scalars "
                            "and numpy arrays")
    return scalars, arrays


def _one_line(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}".splitlines()
    return (text[0] if text else type(exc).__name__)[:500]


def execute(fn: Callable[[dict], dict], case: dict, time_limit_s: float | None) -> dict:
    """Run one case; return ``{"case": ..., "row": ..., "arrays": ..., "status": ...}``."""
    start, cpu = time.perf_counter(), time.process_time()
    tid = threading.get_ident()
    lock, state = threading.Lock(), {"done": False, "fired": False}

    def fire():
        with lock:
            if not state["done"]:
                state["fired"] = True
                _raise_in(tid, CaseTimeout)

    timer = None
    if time_limit_s is not None:
        timer = threading.Timer(time_limit_s, fire)
        timer.daemon = True
        timer.start()
    status, reason, row, arrays = "ran", "", {}, {}
    try:
        try:
            row, arrays = _split_row(fn(dict(case)))
        finally:
            with lock:
                state["done"] = True
            if timer is not None:
                timer.cancel()
    except CaseTimeout:
        status, reason = "timeout", f"exceeded the time limit of {time_limit_s:g} s"
    except Exception as exc:  # a case's failure is data: record it and go on
        log.info("case %s raised", case.get("case_id"), exc_info=True)
        status, reason, row, arrays = "error", _one_line(exc), {}, {}
    if state["fired"] and status == "ran":
        _raise_in(tid, None)  # the limit fired as the case returned: drop the pending raise
        status, reason = "timeout", f"exceeded the time limit of {time_limit_s:g} s"
    return {"case": case, "row": row, "arrays": arrays, "status": status, "reason": reason,
            "elapsed_s": time.perf_counter() - start, "cpu_s": time.process_time() - cpu,
            "worker": f"{socket.gethostname()}:{os.getpid()}"}


# -- progress -------------------------------------------------------------------------------
class SweepProgress:
    """Cases done, failures and time left: a bar on a terminal, else a line every few seconds.

    Parameters
    ----------
    total : int
        Cases in the sweep.
    done : int
        Cases already recorded (resumed).
    stream : file, optional
        Where to write (default ``sys.stderr``).
    interval_s : float
        Seconds between lines when ``stream`` is not a terminal.
    """

    def __init__(self, total: int, done: int = 0, stream=None, interval_s: float = 5.0):
        self.total, self.done, self.before = total, done, done
        self.counts = dict.fromkeys(STATUSES, 0)
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval_s = interval_s
        self._start = time.monotonic()
        self._last = -math.inf

    def update(self, status: str) -> None:
        self.done += 1
        self.counts[status] = self.counts.get(status, 0) + 1
        now = time.monotonic()
        wait = 0.1 if self.tty else self.interval_s
        if now - self._last >= wait or self.done == self.total:
            self._last = now
            self._write(now)

    def _write(self, now: float) -> None:
        ran = self.done - self.before
        left = (self.total - self.done) * (now - self._start) / ran if ran else math.nan
        c = self.counts
        text = (f"{self.done}/{self.total} cases, {c['failed']} failed, {c['error']} errors, "
                f"{c['timeout']} timeouts, {_duration(left)} left")
        if self.tty:
            frac = self.done / max(self.total, 1)
            self.stream.write(f"\rsweep [{'#' * int(30 * frac):<30}] {text}  ")
        else:
            self.stream.write(f"sweep: {text}\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "? s"
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min"


def local_cluster(workers: int):
    """The embedded cluster: ``workers`` processes of one thread, one BLAS thread each.

    The workers' statistical profiler is off: it samples every thread's stack every 10 ms,
    which cost about 6 % of a closed-loop case's CPU time (0.69 against 0.65 s a case).
    """
    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.worker.profile.enabled": False}):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            env=dict(BLAS_ENV), dashboard_address=None,
                            silence_logs=logging.ERROR)


def run_distributed(fn, todo: list[dict], finished, *, scheduler, workers: int,
                     time_limit_s: float | None) -> int:
    """Run ``todo`` on a Dask cluster; returns the worker threads used."""
    from distributed import Client

    cluster = None
    if scheduler is None:
        cluster = local_cluster(workers)
        client = Client(cluster)
    elif isinstance(scheduler, str):
        client = Client(scheduler)
    else:
        client = scheduler
    try:
        return _map(client, fn, todo, finished, time_limit_s)
    finally:
        if client is not scheduler:
            client.close()
        if cluster is not None:
            cluster.close()


def _map(client, fn, todo: list[dict], finished, time_limit_s: float | None) -> int:
    from distributed import wait

    slots = max(1, sum(client.nthreads().values()))
    grace = None if time_limit_s is None else time_limit_s + max(5.0, 0.5 * time_limit_s)
    queue = iter(todo)
    inflight: dict = {}

    # As many cases in flight as worker threads, so a case starts when it is submitted and
    # its deadline can be counted from then.
    def submit() -> None:
        case = next(queue, None)
        if case is not None:
            fut = client.submit(execute, fn, case, time_limit_s, pure=False, retries=0)
            inflight[fut] = (case, time.monotonic())

    for _ in range(slots):
        submit()
    while inflight:
        try:
            done, _ = wait(list(inflight), timeout=1.0, return_when="FIRST_COMPLETED")
        except TimeoutError:
            done = set()
        for fut in done:
            case, _t = inflight.pop(fut)
            try:
                rec = fut.result()
            except Exception as exc:  # noqa: BLE001 (a dead worker is one case's error)
                rec = {"case": case, "row": {}, "arrays": {}, "status": "error",
                       "reason": _one_line(exc), "elapsed_s": math.nan, "cpu_s": math.nan,
                       "worker": ""}
            finished(rec)
            submit()
        if grace is not None:
            now = time.monotonic()
            for fut, (case, t0) in list(inflight.items()):
                if now - t0 > grace:
                    del inflight[fut]
                    fut.cancel()
                    finished({"case": case, "row": {}, "arrays": {}, "status": "timeout",
                              "reason": f"no answer {grace:g} s after it started (limit "
                                        f"{time_limit_s:g} s)",
                              "elapsed_s": now - t0, "cpu_s": math.nan, "worker": ""})
                    submit()
    return slots
