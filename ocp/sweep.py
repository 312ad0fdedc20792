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

import dataclasses
import json
import logging
import math
import sys
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Collection, Hashable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import interrupt
from .sweep_run import (
    BLAS_ENV,
    RUNNER_COLUMNS,
    SCALARS,
    STATUSES,
    CaseTimeout,
    SweepProgress,
    execute,
    local_cluster,
    run_distributed,
)
from .sweep_store import Journal, trajectory_dataset, write_atomic

__all__ = ["BLAS_ENV", "RUNNER_COLUMNS", "STATUSES", "CaseTimeout", "SweepMismatch",
           "SweepProgress", "SweepResult", "case_rng", "case_seed", "clear_worker_cache",
           "load_sweep", "local_cluster", "recipe", "run_sweep", "worker_cache"]

log = logging.getLogger(__name__)

RUNNER_TIMING = ("elapsed_s", "cpu_s", "worker")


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


def clear_worker_cache() -> None:
    """Forget what :func:`worker_cache` built in this process (the next case rebuilds)."""
    with _CACHE_LOCK:
        _CACHE.clear()


# -- the recorded sweep ---------------------------------------------------------------
class SweepMismatch(ValueError):
    """The sweep folder holds another sweep (other case function or other case inputs)."""


def recipe(fn) -> str:
    """A text that names what ``fn`` computes: the ``repr`` of a dataclass instance (its
    settings), else the qualified name. A resumed sweep must have the same recipe."""
    if dataclasses.is_dataclass(fn) and not isinstance(fn, type):
        return repr(fn)
    name = getattr(fn, "__qualname__", type(fn).__qualname__)
    return f"{getattr(fn, '__module__', '')}.{name}"


# -- the result -----------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True, eq=False)
class SweepResult:
    """A sweep's rows and trajectories.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per case, in the order of the cases: ``case_id``, ``status`` (one of
        :data:`STATUSES`), ``reason`` (the failed criterion, the exception or the limit),
        ``elapsed_s`` (wall time) and ``cpu_s`` (this process's CPU time) of the case [s],
        ``worker`` (host:pid), the case's inputs and the row's outputs.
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
        return {"cases": len(self.table), **self.counts(), "ran": self.ran,
                "resumed": self.resumed, "stopped_early": self.stopped_early,
                "workers": self.workers, "elapsed_s": self.elapsed_s,
                "out": str(self.out) if self.out else None}


def _check_cases(cases: Sequence[dict]) -> list[dict]:
    cases = list(cases)
    seen = set()
    for i, case in enumerate(cases):
        if not isinstance(case, dict) or "case_id" not in case:
            raise ValueError(f"case {i} must be a dict with a 'case_id', got {case!r:.80}")
        cid = case["case_id"]
        if isinstance(cid, bool) or not isinstance(cid, (str, int)):
            raise ValueError(f"case_id {cid!r} must be a str or an int")  # noqa: TRY004
        if cid in seen:
            raise ValueError(f"case_id {cid!r} is not unique")
        seen.add(cid)
        for k, v in case.items():
            if not isinstance(v, SCALARS):
                raise ValueError(  # noqa: TRY004 (bad input is a ValueError here)
                    f"case {cid!r}: input {k!r} is a {type(v).__name__}; case inputs are "
                    "flat scalars (str, int, float, bool, None)")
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
    store = Journal(Path(out)) if out is not None else None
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
                finished(execute(fn, case, time_limit_s))
        else:
            n_workers = run_distributed(fn, todo, finished, scheduler=scheduler,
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
                     "elapsed_s": rec["elapsed_s"], "cpu_s": rec.get("cpu_s", math.nan),
                     "worker": rec["worker"],
                     **{k: v for k, v in case.items() if k != "case_id"}, **rec["row"]})
        if trajectories:
            a = rec.get("arrays") or (store.arrays(case["case_id"])
                                      if store is not None and rec.get("has_arrays") else {})
            if a:
                arrays[case["case_id"]] = a
    table = pd.DataFrame(rows)
    dims = getattr(fn, "array_dims", {})
    dataset = trajectory_dataset(arrays, [r["case_id"] for r in rows], dims) if arrays else None
    if store is not None:
        store.out.mkdir(parents=True, exist_ok=True)
        write_atomic(store.out / "results.parquet", lambda p: table.to_parquet(p, index=False))
        if dataset is not None:
            write_atomic(store.out / "trajectories.nc", lambda p: dataset.to_netcdf(p))
    result = SweepResult(table=table, trajectories=dataset, out=store.out if store else None,
                         elapsed_s=time.perf_counter() - start, ran=len(records) - resumed,
                         resumed=resumed, stopped_early=stopped, workers=n_workers,
                         timing_columns=timing)
    log.info("sweep: %s", result.to_json())
    return result


def load_sweep(out: str | Path):
    """The table of a finished sweep (``out/results.parquet``) as a pandas DataFrame."""
    import pandas as pd

    path = Path(out) / "results.parquet"
    if not path.exists():
        raise ValueError(f"{path} does not exist: no finished sweep in {out}")
    return pd.read_parquet(path)
