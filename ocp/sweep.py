"""A sweep runner: map cases to rows, in this process or on a Dask cluster, resumable.

A case is a flat dict of inputs with a unique ``case_id``; a case function maps it to a row,
a flat dict of scalars (``numpy`` arrays in the row go to a separate trajectory store). The
runner records each case's status, never stops on a case that raises or runs too long, writes
each finished row as it arrives (an append-only JSON-lines journal, one line per case) and
skips the recorded cases when the same sweep is run again.

Randomness belongs to the cases, not to the order they run in: :func:`case_seed` gives each
case index its own seed, so a sweep gives the same rows in this process and on any number of
workers.

Building a solver takes seconds, a case a fraction of that, so a case function keeps what it
builds per process with :func:`worker_cache` (keyed by the recipe): every worker builds once.
"""

from __future__ import annotations

import ctypes
import dataclasses
import json
import logging
import math
import os
import socket
import sys
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Collection, Hashable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import interrupt

__all__ = ["STATUSES", "CaseTimeout", "SweepMismatch", "SweepProgress", "SweepResult",
           "case_rng", "case_seed", "load_sweep", "recipe", "run_sweep", "worker_cache"]

log = logging.getLogger(__name__)

#: A case's status: ran and passed the criterion, ran and failed it, raised, ran too long.
STATUSES = ("ok", "failed", "error", "timeout")
#: Columns the runner adds; ``elapsed_s`` and ``worker`` differ from run to run.
RUNNER_COLUMNS = ("case_id", "status", "reason", "elapsed_s", "worker")
RUNNER_TIMING = ("elapsed_s", "worker")
BLAS_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

_Scalar = (str, int, float, bool, type(None))


# -- seeds and the per-process cache --------------------------------------------------------
def case_seed(seed: int, index: int) -> int:
    """The seed of case ``index`` of a sweep seeded with ``seed`` (a 32-bit integer).

    Drawn from ``numpy.random.SeedSequence([seed, index])``: independent streams per case,
    the same whatever order or process the cases run in.
    """
    for name, v in (("seed", seed), ("index", index)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ValueError(f"{name}={v!r} must be an integer >= 0")
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def case_rng(seed: int, index: int) -> np.random.Generator:
    """A random generator for case ``index`` (see :func:`case_seed`)."""
    return np.random.default_rng(case_seed(seed, index))


_CACHE: OrderedDict = OrderedDict()
_CACHE_LOCK = threading.Lock()
_CACHE_SIZE = 8


def worker_cache(key: Hashable, build: Callable[[], Any]) -> Any:
    """``build()`` once per process and ``key``; later calls return the same object.

    The cache holds the last few keys (least recently used dropped), so a sweep over many
    structures does not keep every built solver in memory.
    """
    with _CACHE_LOCK:
        if key in _CACHE:
            _CACHE.move_to_end(key)
            return _CACHE[key]
    value = build()  # outside the lock: a build may take seconds
    with _CACHE_LOCK:
        _CACHE[key] = value
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return value


# -- running one case -----------------------------------------------------------------------
class CaseTimeout(Exception):
    """Raised inside a case that exceeds its time limit."""


class SweepMismatch(ValueError):
    """The sweep folder holds another sweep (other case function or other case inputs)."""


def recipe(fn) -> str:
    """A text that names what ``fn`` computes: the ``repr`` of a dataclass instance (its
    settings), else the qualified name. A resumed sweep must have the same recipe."""
    if dataclasses.is_dataclass(fn) and not isinstance(fn, type):
        return repr(fn)
    name = getattr(fn, "__qualname__", type(fn).__qualname__)
    return f"{getattr(fn, '__module__', '')}.{name}"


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
        elif isinstance(v, _Scalar):
            scalars[k] = v
        else:
            raise TypeError(f"row value {k!r} is a {type(v).__name__}; a row holds scalars "
                            "and numpy arrays")
    return scalars, arrays


def _one_line(exc: BaseException) -> str:
    text = f"{type(exc).__name__}: {exc}".splitlines()
    return (text[0] if text else type(exc).__name__)[:500]


def _execute(fn: Callable[[dict], dict], case: dict, time_limit_s: float | None) -> dict:
    """Run one case; return ``{"case": ..., "row": ..., "arrays": ..., "status": ...}``."""
    start = time.perf_counter()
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
            "elapsed_s": time.perf_counter() - start,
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


# -- the result -----------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True, eq=False)
class SweepResult:
    """A sweep's rows and trajectories.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per case, in the order of the cases: ``case_id``, ``status`` (one of
        :data:`STATUSES`), ``reason`` (the failed criterion, the exception or the limit),
        ``elapsed_s`` [s], ``worker`` (host:pid), the case's inputs and the row's outputs.
    trajectories : xarray.Dataset or None
        The rows' arrays along a ``case`` dimension (padded with NaN), when there are any.
    out : Path or None
        The sweep's folder (``journal.jsonl``, ``results.parquet``, ``trajectories.nc``).
    elapsed_s : float
        Wall time of this run [s].
    ran, resumed : int
        Cases run now, and cases taken from the journal.
    stopped_early : bool
        Interrupted (Ctrl-C): the table holds the cases finished so far; running the same
        sweep again does the rest.
    workers : int
        Worker threads used (1 in serial mode).
    timing_columns : tuple of str
        Columns that differ between two runs of the same sweep (times, workers).
    """

    table: Any
    trajectories: Any = None
    out: Path | None = None
    elapsed_s: float = 0.0
    ran: int = 0
    resumed: int = 0
    stopped_early: bool = False
    workers: int = 1
    timing_columns: tuple[str, ...] = RUNNER_TIMING

    def counts(self) -> dict[str, int]:
        """Cases per status."""
        col = self.table["status"] if len(self.table) else []
        return {s: int(np.sum(np.asarray(col) == s)) for s in STATUSES}

    def comparable(self):
        """The table without its timing columns: equal for two runs of the same sweep."""
        drop = [c for c in self.timing_columns if c in self.table.columns]
        return self.table.drop(columns=drop).reset_index(drop=True)

    def to_json(self) -> dict:
        """Counts, times and where the files are."""
        return {"cases": int(len(self.table)), **self.counts(), "ran": self.ran,
                "resumed": self.resumed, "stopped_early": self.stopped_early,
                "workers": self.workers, "elapsed_s": self.elapsed_s,
                "out": str(self.out) if self.out else None}


# -- the store ------------------------------------------------------------------------------
def _safe_name(case_id) -> str:
    text = str(case_id)
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text)


@dataclass(eq=False)
class _Store:
    """The journal (one JSON line per finished case) and the trajectory files of a sweep."""

    out: Path
    records: dict = field(default_factory=dict)

    @property
    def journal(self) -> Path:
        return self.out / "journal.jsonl"

    @property
    def traj_dir(self) -> Path:
        return self.out / "trajectories"

    def load(self) -> None:
        if not self.journal.exists():
            return
        data = self.journal.read_bytes()
        end = data.rfind(b"\n") + 1
        if end < len(data):
            # A run killed while writing leaves a partial last line: cut it off (so the next
            # record starts on a line of its own), and that case runs again.
            log.warning("%s ends in an incomplete line; its case runs again", self.journal)
            with open(self.journal, "r+b") as fh:
                fh.truncate(end)
        for n, line in enumerate(data[:end].decode().splitlines()):
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                log.warning("%s line %d is not a record; skipped", self.journal, n + 1)
                continue
            self.records[rec["case"]["case_id"]] = rec

    def clear(self) -> None:
        self.journal.unlink(missing_ok=True)
        if self.traj_dir.exists():
            for f in self.traj_dir.glob("*.npz"):
                f.unlink()
        self.records.clear()

    def add(self, rec: dict) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        arrays = rec.pop("arrays", {})
        if arrays:
            self.traj_dir.mkdir(exist_ok=True)
            path = self.traj_dir / f"{_safe_name(rec['case']['case_id'])}.npz"
            tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)
            os.replace(tmp, path)  # a reader sees the whole file or none
        rec["has_arrays"] = bool(arrays)
        with open(self.journal, "a") as fh:
            fh.write(json.dumps(rec, default=_json_default) + "\n")
            fh.flush()
        self.records[rec["case"]["case_id"]] = rec

    def arrays(self, case_id) -> dict:
        path = self.traj_dir / f"{_safe_name(case_id)}.npz"
        if not path.exists():
            return {}
        with np.load(path) as data:
            return {k: data[k] for k in data.files}


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"cannot write {type(o).__name__} to the journal")


def _check_cases(cases: Sequence[dict]) -> list[dict]:
    cases = list(cases)
    seen = set()
    for i, case in enumerate(cases):
        if not isinstance(case, dict) or "case_id" not in case:
            raise ValueError(f"case {i} must be a dict with a 'case_id', got {case!r:.80}")
        cid = case["case_id"]
        if isinstance(cid, bool) or not isinstance(cid, (str, int)):
            raise ValueError(f"case_id {cid!r} must be a str or an int")
        if cid in seen:
            raise ValueError(f"case_id {cid!r} is not unique")
        seen.add(cid)
        for k, v in case.items():
            if not isinstance(v, _Scalar):
                raise ValueError(f"case {cid!r}: input {k!r} is a {type(v).__name__}; case "
                                 "inputs are flat scalars (str, int, float, bool, None)")
    return cases


def _first_difference(a: dict, b: dict) -> str | None:
    """The first input in which two cases differ, as text (``None``: the same)."""
    for k in sorted(set(a) | set(b), key=str):
        x, y = a.get(k, "<missing>"), b.get(k, "<missing>")
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            continue
        if x != y:
            return f"{k} = {x!r} recorded, {y!r} now"
    return None


def _status(rec: dict, criterion) -> tuple[str, str]:
    if rec["status"] != "ran":
        return rec["status"], rec["reason"]
    why = criterion(rec["row"]) if criterion is not None else None
    return ("failed", str(why)) if why else ("ok", "")


# -- the runner -----------------------------------------------------------------------------
def run_sweep(fn: Callable[[dict], dict], cases: Sequence[dict], *,
              out: str | Path | None = None, scheduler=None, workers: int = 2,
              serial: bool = False, time_limit_s: float | None = None,
              criterion: Callable[[dict], str | None] | None = None, resume: bool = True,
              retry: Collection[str] = (), trajectories: bool = True,
              progress: bool | None = None) -> SweepResult:
    """Run ``fn`` on every case and collect one row per case.

    Parameters
    ----------
    fn : callable ``case -> row``
        Picklable for a distributed run (a module-level function or an instance of a
        module-level class). Its optional attribute ``timing_columns`` names the row's
        columns that vary between runs (solve times), ``array_dims`` maps array names to
        dimension names for the trajectory Dataset.
    cases : sequence of dict
        Flat dicts of scalars, each with a unique ``case_id``.
    out : path, optional
        The sweep's folder. Each finished case is appended to ``out/journal.jsonl`` at once
        (its arrays to ``out/trajectories/``); at the end ``out/results.parquet`` and
        ``out/trajectories.nc`` are written. Without ``out`` nothing is written.
    scheduler : str or distributed.Client, optional
        ``tcp://HOST:PORT`` of a running Dask scheduler, or a client; default an embedded
        ``LocalCluster`` of ``workers`` processes with one thread each.
    workers : int
        Processes of the embedded cluster (BLAS threads pinned to 1 in each).
    serial : bool
        Run in this process, one case after the other (no Dask).
    time_limit_s : float, optional
        A case running longer is stopped at its next Python step and recorded as
        ``timeout``; on a cluster a case that has not returned ``max(5, time_limit_s / 2)``
        seconds after that is recorded as ``timeout`` too and the sweep goes on.
    criterion : callable ``row -> str | None``, optional
        The reason a case that ran counts as failed (``None``: it passed). Applied when
        the table is made, so a new criterion re-classifies a resumed sweep.
    resume : bool
        Skip the cases recorded in ``out``'s journal; a recorded case with other inputs under
        the same ``case_id``, or a journal of another :func:`recipe`, raises
        :class:`SweepMismatch`. ``False`` starts the journal afresh.
    retry : collection of str
        Statuses among ``error`` and ``timeout`` whose recorded cases run again on resume.
    trajectories : bool
        Keep the rows' arrays (and write ``trajectories.nc``).
    progress : bool, optional
        Show progress on stderr; default on a terminal only.

    Returns
    -------
    SweepResult
    """
    import pandas as pd

    cases = _check_cases(cases)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers={workers!r} must be an integer >= 1")
    if time_limit_s is not None and not (math.isfinite(time_limit_s) and time_limit_s > 0):
        raise ValueError(f"time_limit_s={time_limit_s!r} must be a finite number > 0")
    bad = set(retry) - {"error", "timeout"}
    if bad:
        raise ValueError(f"retry={sorted(bad)!r} is not allowed; choose from error, timeout")
    start = time.perf_counter()
    store = _Store(Path(out)) if out is not None else None
    records: dict = {}
    timing = tuple(RUNNER_TIMING) + tuple(getattr(fn, "timing_columns", ()))
    if store is not None:
        meta = store.out / "sweep.json"
        if resume:
            store.load()
            old = json.loads(meta.read_text()).get("recipe") if meta.exists() else None
            if store.records and old is not None and old != recipe(fn):
                raise SweepMismatch(f"{store.out} holds a sweep of {old}, not {recipe(fn)}; use "
                                    "another out folder or start afresh (resume=False)")
        else:
            store.clear()
        for case in cases:
            rec = store.records.get(case["case_id"])
            if rec is None:
                continue
            diff = _first_difference(rec["case"], case)
            if diff:
                raise SweepMismatch(
                    f"{store.journal} holds case {case['case_id']!r} with other inputs ({diff});"
                    " use another out folder or start afresh (resume=False)")
            if rec["status"] not in retry:
                records[case["case_id"]] = rec
        store.out.mkdir(parents=True, exist_ok=True)
        meta.write_text(json.dumps({"recipe": recipe(fn), "cases": len(cases),
                                    "timing_columns": list(timing)}, indent=1))
    todo = [c for c in cases if c["case_id"] not in records]
    resumed = len(records)
    show = progress if progress is not None else sys.stderr.isatty()
    bar = SweepProgress(len(cases), resumed) if show else None

    def finished(rec: dict) -> None:
        if not trajectories:
            rec["arrays"] = {}
        if store is not None:
            store.add(rec)
        records[rec["case"]["case_id"]] = rec
        if bar is not None:
            bar.update(_status(rec, criterion)[0])

    n_workers, stopped = (1 if serial else workers), False
    try:
        if not todo:
            pass
        elif serial:
            for case in todo:
                if interrupt.stop_requested() is not None:
                    raise KeyboardInterrupt(interrupt.reason())
                finished(_execute(fn, case, time_limit_s))
        else:
            n_workers = _run_distributed(fn, todo, finished, scheduler=scheduler,
                                         workers=workers, time_limit_s=time_limit_s)
    except KeyboardInterrupt:
        # Like a closed loop: an interrupted sweep returns (and writes) what it has.
        log.warning("sweep interrupted after %d of %d cases; running it again resumes",
                    len(records), len(cases))
        stopped = True
    finally:
        if bar is not None:
            bar.close()
    rows, arrays = [], {}
    for case in cases:
        rec = records.get(case["case_id"])
        if rec is None:
            continue  # interrupted: the journal keeps what ran
        status, reason = _status(rec, criterion)
        rows.append({"case_id": case["case_id"], "status": status, "reason": reason,
                     "elapsed_s": rec["elapsed_s"], "worker": rec["worker"],
                     **{k: v for k, v in case.items() if k != "case_id"}, **rec["row"]})
        if trajectories:
            a = rec.get("arrays") or (store.arrays(case["case_id"])
                                      if store is not None and rec.get("has_arrays") else {})
            if a:
                arrays[case["case_id"]] = a
    table = pd.DataFrame(rows)
    dataset = _dataset(arrays, [r["case_id"] for r in rows], getattr(fn, "array_dims", {})) \
        if arrays else None
    if store is not None:
        store.out.mkdir(parents=True, exist_ok=True)
        _write_atomic(store.out / "results.parquet", lambda p: table.to_parquet(p, index=False))
        if dataset is not None:
            _write_atomic(store.out / "trajectories.nc", lambda p: dataset.to_netcdf(p))
    result = SweepResult(table=table, trajectories=dataset, out=store.out if store else None,
                         elapsed_s=time.perf_counter() - start, ran=len(records) - resumed,
                         resumed=resumed, stopped_early=stopped, workers=n_workers,
                         timing_columns=timing)
    log.info("sweep: %s", result.to_json())
    return result


def _write_atomic(path: Path, write: Callable[[Path], None]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    write(tmp)
    os.replace(tmp, path)


def _dataset(arrays: dict, order: list, dims: dict):
    """The cases' arrays stacked along ``case``, NaN-padded to the longest of each dimension."""
    import xarray as xr

    ids = [cid for cid in order if cid in arrays]
    names = sorted({k for a in arrays.values() for k in a})
    dim_names, sizes = {}, {}
    for name in names:
        ndim = max(arrays[c][name].ndim for c in ids if name in arrays[c])
        d = tuple(dims.get(name, ())) or tuple(f"{name}_dim{i}" for i in range(ndim))
        if len(d) != ndim:
            raise ValueError(f"array_dims[{name!r}]={d!r} does not match its {ndim} dimensions")
        dim_names[name] = d
        for c in ids:
            if name in arrays[c]:
                for dn, n in zip(d, arrays[c][name].shape):
                    sizes[dn] = max(sizes.get(dn, 0), n)
    data = {}
    for name in names:
        d = dim_names[name]
        block = np.full((len(ids), *[sizes[dn] for dn in d]), np.nan)
        for j, c in enumerate(ids):
            if name in arrays[c]:
                a = arrays[c][name]
                block[(j, *[slice(0, n) for n in a.shape])] = a
        data[name] = (("case", *d), block)
    return xr.Dataset(data, coords={"case": [str(c) for c in ids]})


def _run_distributed(fn, todo: list[dict], finished, *, scheduler, workers: int,
                     time_limit_s: float | None) -> int:
    """Run ``todo`` on a Dask cluster; returns the worker threads used."""
    from distributed import Client, LocalCluster

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               env=dict(BLAS_ENV), dashboard_address=None,
                               silence_logs=logging.ERROR)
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
            fut = client.submit(_execute, fn, case, time_limit_s, pure=False, retries=0)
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
            except Exception as exc:  # the worker died or the task failed outside the case
                rec = {"case": case, "row": {}, "arrays": {}, "status": "error",
                       "reason": _one_line(exc), "elapsed_s": math.nan, "worker": ""}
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
                              "elapsed_s": now - t0, "worker": ""})
                    submit()
    return slots


def load_sweep(out: str | Path):
    """The table of a finished sweep (``out/results.parquet``) as a pandas DataFrame."""
    import pandas as pd

    path = Path(out) / "results.parquet"
    if not path.exists():
        raise ValueError(f"{path} does not exist: no finished sweep in {out}")
    return pd.read_parquet(path)
