"""The sweep benchmark of issue 9: a design sweep and a Monte Carlo sweep, side by side.

Run: ``python benchmarks/sweep.py [--n 16] [--workers 2]``.

The workers need a core each to show their throughput: on a machine shared with other work the
figure drops (the benchmark prints the load average then, and the CPU time per case beside the
wall time).

Design sweep: the paper preset with moving masses 0.2, 0.25 and 0.3 kg, each planned to
(1, 0), (1.5, 0.5) and (2, 0) m in 4 s (N = 40, IPOPT) and replayed through cvodes. First in a
fresh compile cache (the libraries compiled for the nine cases are counted), then again with
that cache warm and this process's built objects forgotten, as a new run would see it; and,
for comparison, the way without the sweep: a planner built for every case (warm cache too).

Monte Carlo: ``--n`` closed-loop runs of a 5 s circle (radius 0.6 m, 0.3 m/s, 20 Hz RTI)
against plants 10 % off with a further +-10 % on the shell mass, 1 mm noise and a push of
0.5-2 N at a random time and direction; serially in this process, then on an embedded Dask
cluster of ``--workers`` processes. Both with the tracker already built where they run (in
this process; on every worker), so the figures are the sweep's own throughput; the cluster's
start and its builds are printed apart. Per-task overhead: the workers' wall time not spent
inside cases, per case. The two tables must be equal apart from their timing columns.
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from ocp.rolling import RollTask, build_planner, replay
from ocp.rolling.sweeps import McCase, McScenario, ParamError, design_sweep, mc_cases
from ocp.sweep import clear_worker_cache, local_cluster, run_sweep
from sphererobot import RobotParams, SphereRobot

MASSES = (0.2, 0.25, 0.3)
TARGETS = ((1.0, 0.0), (1.5, 0.5), (2.0, 0.0))
HORIZON = 4.0
TODAY_DESIGN_S = 41.0  # the figure for the nine cases before this sweep
SCENARIO = McScenario(path="circle", radius=0.6, speed=0.3, duration=5.0, mismatch=0.1,
                      noise=1e-3, push_force=(0.5, 2.0))
ERRORS = (ParamError(name="shell_mass", kind="uniform", scale=0.1),)


def design_figures() -> dict:
    """Compiles, cold and warm times of the design sweep, and of a planner per case."""
    grid = {"moving_mass": list(MASSES)}
    with tempfile.TemporaryDirectory() as cache:
        old = os.environ.get("SPHEREROBOT_CACHE")
        os.environ["SPHEREROBOT_CACHE"] = cache
        try:
            clear_worker_cache()
            t0 = time.perf_counter()
            cold = design_sweep(grid=grid, targets=TARGETS, horizons=[HORIZON], serial=True)
            cold_s = time.perf_counter() - t0
            compiles = len(list(Path(cache).glob("*.so")))
            print(f"  design sweep, fresh cache: {cold_s:.1f} s, {compiles} compiles",
                  flush=True)
            clear_worker_cache()
            t0 = time.perf_counter()
            warm = design_sweep(grid=grid, targets=TARGETS, horizons=[HORIZON], serial=True)
            warm_s = time.perf_counter() - t0
            new = len(list(Path(cache).glob("*.so"))) - compiles
            print(f"  design sweep, warm cache: {warm_s:.1f} s", flush=True)
            t0 = time.perf_counter()
            per_case = []
            for m in MASSES:
                robot = SphereRobot(RobotParams.paper().replace(moving_mass=m), "quaternion")
                for target in TARGETS:
                    plan = build_planner(robot, RollTask(target=target, horizon=HORIZON)).solve()
                    per_case.append(replay(plan, tol=1e-10)["miss_to_target_m"]
                                    if plan.success else np.nan)
            per_case_s = time.perf_counter() - t0
            print(f"  a planner per case, warm cache: {per_case_s:.1f} s", flush=True)
        finally:
            if old is None:
                os.environ.pop("SPHEREROBOT_CACHE", None)
            else:
                os.environ["SPHEREROBOT_CACHE"] = old
            clear_worker_cache()
    t = warm.table
    return {"cases": len(t), "compiles": compiles, "compiles_warm": new, "cold_s": cold_s,
            "warm_s": warm_s, "per_case_s": per_case_s,
            "feasible": int(np.sum(t["outcome"] == "feasible")),
            "max_replay_miss_m": float(np.nanmax(t["replay_miss_m"])),
            "solve_time_median_s": float(np.median(t["solve_time_s"])),
            "same_as_cold": bool(cold.comparable().equals(warm.comparable()))}


def mc_figures(n: int, workers: int) -> dict:
    """Serial and distributed throughput of the Monte Carlo sweep."""
    from distributed import Client

    fn = McCase(scenario=SCENARIO)
    cases = mc_cases(SCENARIO, n, seed=0, param_errors=ERRORS)
    logging.disable(logging.WARNING)  # one warning per failed controller step otherwise
    try:
        t0 = time.perf_counter()
        fn.tracker()
        build_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        serial = run_sweep(fn, cases, serial=True)
        serial_s = time.perf_counter() - t0
        print(f"  {n} runs serially: {serial_s:.1f} s (tracker built in {build_s:.1f} s)",
              flush=True)
        t0 = time.perf_counter()
        with local_cluster(workers) as cluster, Client(cluster) as client:
            start_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            client.run(fn.prepare)  # every worker builds its tracker once
            worker_build_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            dist = run_sweep(fn, cases, scheduler=client)
            dist_s = time.perf_counter() - t0
        print(f"  {n} runs on {workers} workers: {dist_s:.1f} s (cluster start {start_s:.1f} s,"
              f" trackers built in {worker_build_s:.1f} s)", flush=True)
    finally:
        logging.disable(logging.NOTSET)
    busy = float(np.sum(dist.table["elapsed_s"]))
    return {"n": n, "workers": workers, "serial_s": serial_s, "dist_s": dist_s,
            "speedup": serial_s / dist_s, "start_s": start_s,
            "worker_build_s": worker_build_s,
            "case_s_serial": float(np.mean(serial.table["elapsed_s"])),
            "case_s_dist": busy / n,
            "cpu_s_serial": float(np.mean(serial.table["cpu_s"])),
            "cpu_s_dist": float(np.mean(dist.table["cpu_s"])),
            "overhead_ms": 1e3 * (dist_s * workers - busy) / n,
            "failed": serial.counts()["failed"],
            "rms_median_mm": 1e3 * float(np.median(serial.table["rms_error_m"])),
            "same_rows": bool(serial.comparable().equals(dist.comparable()))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=16, help="Monte Carlo runs (default 16)")
    parser.add_argument("--workers", type=int, default=2, help="Dask workers (default 2)")
    args = parser.parse_args()
    start = time.perf_counter()
    print(f"design sweep: {len(MASSES)} moving masses x {len(TARGETS)} targets in "
          f"{HORIZON:g} s", flush=True)
    d = design_figures()
    print(f"Monte Carlo: {args.n} runs of a {SCENARIO.duration:g} s circle", flush=True)
    m = mc_figures(args.n, args.workers)

    rows = [
        ("cases", f"{d['cases']}", f"{m['n']}"),
        ("compiles (fresh cache / warm)", f"{d['compiles']} / {d['compiles_warm']}", "-"),
        ("time, fresh cache", f"{d['cold_s']:.1f} s", "-"),
        ("time, warm cache (sweep)", f"{d['warm_s']:.1f} s", "-"),
        ("time, a planner per case", f"{d['per_case_s']:.1f} s", "-"),
        ("serial", "-", f"{m['serial_s']:.1f} s ({m['n'] / m['serial_s']:.2f} cases/s)"),
        (f"{m['workers']} Dask workers", "-",
         f"{m['dist_s']:.1f} s ({m['n'] / m['dist_s']:.2f} cases/s)"),
        ("throughput ratio", "-", f"{m['speedup']:.2f}x"),
        ("time in a case, serial / on a worker", f"{d['solve_time_median_s']:.2f} s solve",
         f"{m['case_s_serial']:.2f} s / {m['case_s_dist']:.2f} s"),
        ("CPU in a case, serial / on a worker", "-",
         f"{m['cpu_s_serial']:.2f} s / {m['cpu_s_dist']:.2f} s"),
        ("per-task overhead", "-", f"{m['overhead_ms']:.0f} ms"),
        ("cluster start, worker builds", "-",
         f"{m['start_s']:.1f} s, {m['worker_build_s']:.1f} s"),
        ("outcomes", f"{d['feasible']} feasible", f"{m['failed']} failed"),
        ("accuracy", f"replay miss <= {d['max_replay_miss_m']:.1e} m",
         f"RMS error median {m['rms_median_mm']:.1f} mm"),
        ("same rows", f"warm = fresh: {'yes' if d['same_as_cold'] else 'NO'}",
         f"serial = Dask: {'yes' if m['same_rows'] else 'NO'}"),
    ]
    w = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows + [("", "design sweep", "")])
    print(f"\n{'':<{w}}  {'design sweep':<{w1}}  Monte Carlo")
    print("-" * (w + w1 + 40))
    for label, a, b in rows:
        print(f"{label:<{w}}  {a:<{w1}}  {b}")
    goals = {
        "design: one compile for all designs": d["compiles"] == 1,
        f"design: warm sweep <= {TODAY_DESIGN_S / 4:.2f} s (a quarter of {TODAY_DESIGN_S:g} s)":
            d["warm_s"] <= TODAY_DESIGN_S / 4,
        f"Monte Carlo: {m['workers']} workers >= 1.7x serial": m["speedup"] >= 1.7,
        "same seed, same rows serial or distributed": m["same_rows"],
    }
    print("\ngoals (issue 9): " + "; ".join(f"{k}: {'met' if v else 'NOT met'}"
                                             for k, v in goals.items()))
    if m["speedup"] < 1.7 and m["case_s_dist"] > 1.3 * m["cpu_s_dist"]:
        print(f"note: a case on a worker took {m['case_s_dist']:.2f} s of wall time for "
              f"{m['cpu_s_dist']:.2f} s of CPU: the workers did not get a core each (load "
              f"average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    print(f"\ntotal benchmark time {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
