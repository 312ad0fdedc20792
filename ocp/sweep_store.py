"""The files of a sweep: the journal of finished cases, their arrays, the trajectory Dataset.

Part of :mod:`ocp.sweep`. The journal is append-only JSON lines written by the one process
that collects the rows; array files and the merged tables are written under a temporary
name and moved into place, so a reader sees a whole file or none.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["Journal", "trajectory_dataset", "write_atomic"]

log = logging.getLogger(__name__)


def _safe_name(case_id) -> str:
    text = str(case_id)
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in text)


@dataclass(eq=False)
class Journal:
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


def write_atomic(path: Path, write: Callable[[Path], None]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    write(tmp)
    os.replace(tmp, path)


def trajectory_dataset(arrays: dict, order: list, dims: dict):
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
