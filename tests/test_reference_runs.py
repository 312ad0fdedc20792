"""Small stored runs (``tests/data/*.npz``) replayed and compared tightly.

The runs are defined once, in ``tests/data/make_reference_runs.py`` (which also regenerates
the files). The tolerances are a few orders above the solvers' own (cvodes at 1e-10, IPOPT at
1e-8, HPIPM at 1e-6 on the QP) and far below what a bug moves: a wrong factor in the step
Jacobian moved this plan's torques by 0.15 N m and its cost by 0.03, a swapped weight the closed
loop's path by 30 mm. On the machine that made the files the runs repeat bit for bit.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parent / "data"


def _runs():
    spec = importlib.util.spec_from_file_location("make_reference_runs",
                                                  DATA / "make_reference_runs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


RUNS = _runs()


def _stored(name: str) -> dict[str, np.ndarray]:
    with np.load(DATA / f"{name}.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _compare(new: dict, old: dict, atol: dict) -> None:
    assert set(new) == set(old)
    for key, want in old.items():
        got = np.asarray(new[key])
        assert got.shape == want.shape, key
        np.testing.assert_allclose(got, want, rtol=0, atol=atol.get(key, 0.0), err_msg=key)


def test_simulation__matches_the_stored_run_to_1e_9():
    _compare(RUNS.simulation_run(), _stored("simulation"),
             {"t": 0.0, "x": 1e-9, "u": 1e-9, "energy": 1e-9})


def test_plan__matches_the_stored_plan_and_replay():
    old = _stored("plan")
    assert bool(old["success"])
    # The replay's end: a few 1e-5 m from the plan's (the RK4 error), stored to 1e-9 m.
    _compare(RUNS.plan_run(), old, {"x": 1e-7, "u": 1e-6, "cost": 1e-9 * float(old["cost"]),
                                    "replay_end_m": 1e-9, "replay_max_deviation_m": 1e-9})


def test_mpc__matches_the_stored_closed_loop():
    old = _stored("mpc")
    assert old["success"].all() and old["u"].shape == (10, 4)
    # The condensed C iteration solves each QP to 1e-10 (a swapped weight moved the torques by
    # 2 N m and the path by 30 mm).
    _compare(RUNS.mpc_run(), old, {"x": 1e-8, "u": 1e-7, "position": 1e-8, "reference": 1e-12})


def test_mpc_hpipm__matches_its_stored_closed_loop_and_the_condensed_one():
    old = _stored("mpc_hpipm")
    assert old["success"].all() and old["u"].shape == (10, 4)
    # HPIPM stops at 1e-6 on each QP, and ten steps compound it: 1e-5 N m, 1e-6 m.
    _compare(RUNS.mpc_hpipm_run(), old, {"x": 1e-6, "u": 1e-5, "position": 1e-6,
                                         "reference": 1e-12})
    # The two controllers solve the same QPs: apart only by HPIPM's tolerance.
    condensed = _stored("mpc")
    assert np.abs(condensed["position"] - old["position"]).max() < 1e-4
    assert np.abs(condensed["u"] - old["u"]).max() < 0.1  # 0.07 N m seen, of 5

