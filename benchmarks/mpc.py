"""The MPC benchmark of issue 5: closed-loop tracking with our controllers and with do-mpc.

Run: ``python benchmarks/mpc.py [--duration 10] [--do-mpc-duration 10] [--no-do-mpc]``.

The reference scenario: paper preset, 20 Hz, horizon N = 20 at 0.05 s, RK4 with 2 sub-steps,
0.01 <= d_i <= 0.9 m (soft in our controller: a heavy cost on the violation), |tau_i| <= 5 N m; the
reference is ``benchmark_path()`` (along +x with the speed ramping 0 -> 0.4 m/s in 1 s,
straight for 1.2 m, then a circle of radius 0.6 m), 10 s; the plant is cvodes at 1e-10 with
end stops. Rows: the real-time iteration nominal; the real-time iteration against a plant
off by 10 % (``mismatched(params, 0.1)``: masses and inertia +10 %, radius +1 %, rolling and
motor damping added) with 1 mm measurement noise on x, y and the d_i; the full solve
(IPOPT, Gauss-Newton) nominal, with the default cap of 20 iterations and with 100. Step times are the controller's own
(linearisation + QP, or the IPOPT call), per control period.

Then do-mpc (the ``bench`` extra) on our quaternion model's ``robot.f``: its defaults
(orthogonal collocation, IPOPT with the exact Hessian), n_horizon = 20, t_step = 0.05 s, the
same least-squares stage and terminal costs as ours (``dt/2 |res|^2`` per interval, the
reference as a time-varying parameter), hard state bounds 0.01 <= d_i <= 0.9 m and
|tau_i| <= 5 N m, simulated against our Plant (not do-mpc's simulator). Its step time is the
wall time of ``make_step``.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
import warnings

import casadi as ca
import numpy as np

from ocp.mpc import MpcController, MpcOptions
from ocp.rolling.planning import rest_state
from ocp.rolling.references import PathReference, benchmark_path
from ocp.rolling.tracking import (
    Tracker,
    TrackingSpec,
    build_tracker,
    mismatched,
    track,
    tracking_metrics,
    tracking_residuals,
)
from ocp.solvers import SolverOptions
from sphererobot import RobotParams, SphereRobot
from sphererobot.plant import Plant

RAIL_RANGE = (0.01, 0.9)  # [m]
TORQUE_LIMIT = 5.0  # [N m]
PLANT_TOL = 1e-10
COLUMNS = ("rms_tracking_error_m", "max_tracking_error_m", "step_time_median_s",
           "step_time_p95_s", "step_time_p99_s", "step_time_max_s", "solver_failures")
HEAD = ("rms m", "max m", "median ms", "p95 ms", "p99 ms", "max ms", "failures", "iter med")


def spec(scheme: str) -> TrackingSpec:
    return TrackingSpec(intervals=20, dt=0.05, substeps=2, scheme=scheme,
                        rail_range=RAIL_RANGE, torque_limit=TORQUE_LIMIT)


def full_tracker(robot: SphereRobot, max_iter: int) -> Tracker:
    """The full-solve tracker with IPOPT's iteration cap raised (TrackingSpec has no option)."""
    base = build_tracker(robot, spec("full"))
    options = MpcOptions(scheme="full", solver=SolverOptions(
        solver="ipopt", max_iter=max_iter, tol=1e-6, hessian="gauss-newton"))
    return Tracker(robot=robot, spec=base.spec, rail_range=base.rail_range,
                   controller=MpcController(base.controller.transcription, options))


def run_ours(robot: SphereRobot, reference: PathReference, duration: float) -> dict:
    rows = {}
    mismatch = {"plant_params": mismatched(robot.params, 0.1), "noise": 1e-3}
    cases = [
        ("rti nominal", "rti", {}),
        ("rti 10% mismatch, 1 mm noise", "rti", mismatch),
        ("full nominal (max_iter 20)", "full", {}),
        ("full nominal, max_iter 100", "full100", {}),
    ]
    trackers = {}
    for label, scheme, kwargs in cases:
        if scheme not in trackers:
            t0 = time.perf_counter()
            trackers[scheme] = full_tracker(robot, 100) if scheme == "full100" else \
                build_tracker(robot, spec(scheme))
            print(f"  built {scheme} in {time.perf_counter() - t0:.1f} s", flush=True)
        t0 = time.perf_counter()
        logging.disable(logging.WARNING)  # one warning per failed step otherwise
        try:
            result = track(trackers[scheme], reference, duration=duration,
                           plant_tol=PLANT_TOL, progress=False, **kwargs)
        finally:
            logging.disable(logging.NOTSET)
        m = result.metrics()
        m["run_s"] = time.perf_counter() - t0
        m["iterations_median"] = float(np.median(result.iterations))
        m["iterations_max"] = int(np.max(result.iterations))
        rows[label] = m
        print(f"  ran {label} in {m['run_s']:.1f} s", flush=True)
    return rows


# -- do-mpc ----------------------------------------------------------------------------------

def run_do_mpc(robot: SphereRobot, reference: PathReference, duration: float) -> dict | None:
    """do-mpc on our dynamics against our Plant; ``None`` when do-mpc is not installed."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its optional ONNX/OPC UA/torch features
        try:
            import do_mpc
        except ImportError:
            return None
        return _run_do_mpc(do_mpc, robot, reference, duration)


def _run_do_mpc(do_mpc, robot: SphereRobot, reference: PathReference, duration: float) -> dict:
    s = spec("rti")
    N, dt = s.intervals, s.dt
    stage, terminal = tracking_residuals(robot, s)

    t0 = time.perf_counter()
    model = do_mpc.model.Model("continuous", "SX")
    x = model.set_variable("_x", "x", shape=(robot.nx, 1))
    tau = model.set_variable("_u", "tau", shape=(robot.nu, 1))
    ref = model.set_variable("_tvp", "ref", shape=(4, 1))
    model.set_rhs("x", robot.f(x, tau))
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = N
    mpc.settings.t_step = dt
    mpc.settings.store_full_solution = False
    mpc.settings.supress_ipopt_output()
    # do-mpc sums lterm over the intervals without a time step: dt/2 |res|^2 is our cost.
    mpc.set_objective(lterm=0.5 * dt * ca.sumsqr(stage(x, tau, ref)),
                      mterm=0.5 * ca.sumsqr(terminal(x, ref)))
    mpc.set_rterm(tau=0.0)
    lbx, ubx = np.full(robot.nx, -np.inf), np.full(robot.nx, np.inf)
    lbx[robot.rail_indices], ubx[robot.rail_indices] = RAIL_RANGE
    mpc.bounds["lower", "_x", "x"] = lbx
    mpc.bounds["upper", "_x", "x"] = ubx
    mpc.bounds["lower", "_u", "tau"] = -TORQUE_LIMIT
    mpc.bounds["upper", "_u", "tau"] = TORQUE_LIMIT
    template = mpc.get_tvp_template()

    def tvp_fun(t_now):
        times = t_now + dt * np.arange(N + 1)
        values = np.hstack([reference.position(times), reference.velocity(times)])
        for k in range(N + 1):
            template["_tvp", k, "ref"] = values[k]
        return template

    mpc.set_tvp_fun(tvp_fun)
    mpc.setup()
    build_s = time.perf_counter() - t0

    plant = Plant(SphereRobot(robot.params, "quaternion"), tol=PLANT_TOL)
    x_now = rest_state(robot, rail_range=RAIL_RANGE)
    mpc.x0 = x_now
    mpc.set_initial_guess()  # do-mpc's default: x0 at every point, zero torques
    steps = round(duration / dt)
    xs, times, failures, iters = [x_now], [], 0, []
    ix, iy = robot.index("x"), robot.index("y")
    for _ in range(steps):
        start = time.perf_counter()
        u = np.asarray(mpc.make_step(x_now), dtype=float).ravel()
        times.append(time.perf_counter() - start)
        stats = mpc.solver_stats
        failures += int(not stats["success"])
        iters.append(int(stats["iter_count"]))
        x_now = plant.step(x_now, np.clip(u, -TORQUE_LIMIT, TORQUE_LIMIT), dt)
        xs.append(x_now)
        if not np.all(np.isfinite(x_now)):
            break
    X = np.array(xs)
    t = dt * np.arange(len(X))
    err = np.linalg.norm(X[:, [ix, iy]] - reference.position(t), axis=1)
    st = np.array(times)
    return {
        **tracking_metrics(err, st, failures),
        "steps": len(st), "duration_s": float(len(st) * dt), "build_s": build_s,
        "iterations_median": float(np.median(iters)), "end_stop_impacts": plant.impacts,
    }


def _row(label: str, m: dict) -> str:
    return (f"{label:<32} {m['rms_tracking_error_m']:8.4f} {m['max_tracking_error_m']:8.4f} "
            f"{1e3 * m['step_time_median_s']:10.2f} {1e3 * m['step_time_p95_s']:8.2f} "
            f"{1e3 * m['step_time_p99_s']:8.2f} {1e3 * m['step_time_max_s']:8.2f} "
            f"{m['solver_failures']:9d} {m['iterations_median']:9g}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="run length [s]")
    parser.add_argument("--do-mpc-duration", type=float, default=10.0,
                        help="do-mpc run length [s] (it is slow; default the full 10 s)")
    parser.add_argument("--no-do-mpc", action="store_true", help="skip do-mpc")
    args = parser.parse_args()
    start = time.perf_counter()
    robot = SphereRobot(RobotParams.paper(), "quaternion")
    reference = benchmark_path()
    print(f"P2 MPC: paper preset, 20 Hz, N = 20 at 0.05 s, RK4 x 2, {RAIL_RANGE[0]} <= d_i <= "
          f"{RAIL_RANGE[1]} m, |tau_i| <= {TORQUE_LIMIT:g} N m, benchmark_path() "
          f"({reference.length:.2f} m), {args.duration:g} s, plant cvodes {PLANT_TOL:g}")
    rows = run_ours(robot, reference, args.duration)
    dm = None
    if not args.no_do_mpc:
        print(f"  running do-mpc for {args.do_mpc_duration:g} s ...", flush=True)
        dm = run_do_mpc(robot, reference, args.do_mpc_duration)
    print()
    header = (f"{'controller':<32} {HEAD[0]:>8} {HEAD[1]:>8} {HEAD[2]:>10} {HEAD[3]:>8} "
              f"{HEAD[4]:>8} {HEAD[5]:>8} {HEAD[6]:>9} {HEAD[7]:>9}")
    print(header)
    print("-" * len(header))
    for label, m in rows.items():
        print(_row(label, m))
    rti = rows["rti nominal"]
    if args.no_do_mpc:
        pass
    elif dm is None:
        print("do-mpc not installed (pip install '.[bench]')")
    else:
        label = "do-mpc (collocation + IPOPT)"
        if dm["duration_s"] < args.duration:
            label = f"do-mpc, first {dm['duration_s']:g} s"
        print(_row(label, dm))
        print(f"\ndo-mpc: build {dm['build_s']:.1f} s, {dm['steps']} steps, median "
              f"{dm['iterations_median']:g} IPOPT iterations; its first step is a cold solve "
              "from x0 everywhere (ours are warmed up before the loop); hard rail bounds")
        ratio = {k: dm[k] / rti[k] for k in ("step_time_median_s", "step_time_max_s",
                                              "rms_tracking_error_m")}
        dm["ratio_to_rti"] = ratio
        print(f"ratio do-mpc / our RTI: median step {ratio['step_time_median_s']:.0f}x, "
              f"max step {ratio['step_time_max_s']:.0f}x, "
              f"RMS error {ratio['rms_tracking_error_m']:.2f}x")
    mism = rows["rti 10% mismatch, 1 mm noise"]
    goals = {
        "rti median < 2 ms": rti["step_time_median_s"] < 2e-3,
        "rti p99 < 10 ms": rti["step_time_p99_s"] < 10e-3,
        "rti RMS <= 0.02 m nominal": rti["rms_tracking_error_m"] <= 0.02,
        "rti RMS <= 0.05 m with mismatch and noise": mism["rms_tracking_error_m"] <= 0.05,
        "no stopped loop with mismatch and noise": not mism["stopped_early"],
    }
    print("\ngoals (issue 5): " + "; ".join(f"{k}: {'met' if v else 'NOT met'}"
                                            for k, v in goals.items()))
    record = {"scenario": {"preset": "paper", "rate_hz": 20, "horizon": 20, "dt_s": 0.05,
                           "substeps": 2, "rail_range_m": list(RAIL_RANGE),
                           "torque_limit_Nm": TORQUE_LIMIT, "path": "benchmark_path()",
                           "duration_s": args.duration, "plant_tol": PLANT_TOL},
              "results": rows, "do_mpc": dm, "goals": goals}
    print("\n" + json.dumps(record, indent=1, default=lambda o: o.item()
                            if isinstance(o, np.generic) else str(o)))
    print(f"\ntotal benchmark time {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
