"""Issue 12: the real-time iteration as one generated C call, against the RTI tracker.

Run: ``python benchmarks/mpc_c.py [--duration 10] [--fresh] [--no-variants] [--no-scalar]``.

The scenario of ``benchmarks/mpc.py`` (paper preset, 20 Hz, N = 20 at 0.05 s, RK4 x 2,
0.01 <= d_i <= 0.9 m soft, |tau_i| <= 5 N m, ``benchmark_path()``, 10 s, plant cvodes 1e-10
with end stops), nominal. Every controller runs its own closed loop against its own plant,
all in lockstep in one process (step k of every variant, then step k + 1), so that the
machine's load (2 shared cores) falls on all of them alike; the ratios are the figures to
trust. Columns: the tracking error (RMS and max), the controller's own step time (as
``track`` records it: for the tracker the linearisation + HPIPM, for the C controller the one
ctypes call that does the whole iteration), the whole ``controller.step`` call from Python,
and for the C variants where the time goes inside the call (linearise, condense, QP).
``--fresh`` builds the C variants in an empty cache to time a first build.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import tempfile
import time

import numpy as np

from ocp.rolling.planning import rest_state
from ocp.rolling.references import benchmark_path
from ocp.rolling.tracking import (
    Tracker,
    TrackingSpec,
    build_tracker,
    track,
    tracking_metrics,
)
from ocp.rti_c import CondensedRtiController, CondensedRtiOptions
from sphererobot import RobotParams, SphereRobot
from sphererobot.plant import Plant

RAIL_RANGE = (0.01, 0.9)  # [m]
TORQUE_LIMIT = 5.0  # [N m]
PLANT_TOL = 1e-10
ACADOS_O2_MS = 1.48  # acados SQP_RTI on the same model and problem, -O2 (issue 12's text)

NATIVE3 = ("-O3", "-march=native")
VARIANTS = {
    # label: CondensedRtiOptions
    "condensed-c, 4 stages per vector (default)": CondensedRtiOptions(),
    "condensed-c, scalar linearisation": CondensedRtiOptions(simd=False),
    "condensed-c, scalar, model -O3 native": CondensedRtiOptions(
        simd=False, model_flags=NATIVE3, solver_flags=NATIVE3),
    "condensed-c, 4 per vector, portable -O1": CondensedRtiOptions(
        model_flags=("-O1",), solver_flags=("-O1",)),
    "condensed-c, 4 per vector, solver -O2 native": CondensedRtiOptions(
        solver_flags=("-O2", "-march=native")),
    "condensed-c, 4 per vector, solver -O2 native, vect. dynamic": CondensedRtiOptions(
        solver_flags=("-O2", "-march=native", "-fvect-cost-model=dynamic")),
}
DEFAULT = next(iter(VARIANTS))


class _Run:
    """One controller's closed loop, advanced a step at a time."""

    def __init__(self, label, controller, tracker, robot, reference, x0, steps):
        self.label, self.controller, self.tracker = label, controller, tracker
        self.reference, self.steps = reference, steps
        self.plant = Plant(SphereRobot(robot.params, "quaternion"), tol=PLANT_TOL)
        self.x, self.dt = np.array(x0, float), tracker.spec.dt
        self.ix, self.iy = robot.index("x"), robot.index("y")
        self.pos, self.t, self.step_s, self.call_s, self.iters, self.fail = [], [], [], [], [], 0
        self.parts = []
        controller.reset()
        controller.warm_up(self.x, tracker.refs(reference, 0.0))

    def advance(self, k: int) -> None:
        t = k * self.dt
        self.pos.append(self.x[[self.ix, self.iy]].copy())
        self.t.append(t)
        refs = self.tracker.refs(self.reference, t)
        start = time.perf_counter()
        s = self.controller.step(self.x, refs)
        self.call_s.append(time.perf_counter() - start)
        self.step_s.append(s.solve_time_s)
        self.iters.append(s.iterations)
        self.fail += int(not s.success)
        info = getattr(self.controller, "last_info", None)
        if info is not None:
            self.parts.append(info[5:8].copy())
        u = np.clip(s.u, -TORQUE_LIMIT, TORQUE_LIMIT)
        self.x = self.plant.step(self.x, u, self.dt)

    def metrics(self) -> dict:
        self.pos.append(self.x[[self.ix, self.iy]].copy())
        self.t.append(len(self.step_s) * self.dt)
        err = np.linalg.norm(np.array(self.pos) - self.reference.position(np.array(self.t)),
                             axis=1)
        m = tracking_metrics(err, np.array(self.step_s), self.fail)
        m["call_median_s"] = float(np.median(self.call_s))
        m["iterations_median"] = float(np.median(self.iters))
        if self.parts:
            m["linearise_condense_qp_median_s"] = np.median(self.parts, axis=0).tolist()
        return m


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="run length [s]")
    parser.add_argument("--fresh", action="store_true",
                        help="build the C variants in an empty cache (times a first build)")
    parser.add_argument("--no-variants", action="store_true",
                        help="only the default C variant against the tracker")
    parser.add_argument("--no-scalar", action="store_true",
                        help="leave out the variants with CasADi's scalar linearisation (each "
                             "compiles 1.8 MB of C, minutes on a loaded machine)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    robot = SphereRobot(RobotParams.paper(), "quaternion")
    reference = benchmark_path()
    spec = TrackingSpec(intervals=20, dt=0.05, substeps=2, scheme="rti",
                        rail_range=RAIL_RANGE, torque_limit=TORQUE_LIMIT)
    t0 = time.perf_counter()
    tracker = build_tracker(robot, spec)
    print(f"tracker built in {time.perf_counter() - t0:.1f} s", flush=True)
    tr = tracker.controller.transcription
    if args.fresh:
        os.environ["SPHEREROBOT_CACHE"] = tempfile.mkdtemp(prefix="rti_c_bench_")
    controllers, builds = {}, {}
    for label, options in VARIANTS.items():
        if (args.no_variants and label != DEFAULT) or (args.no_scalar and not options.simd):
            continue
        t0 = time.perf_counter()
        controllers[label] = CondensedRtiController(tr, options)
        builds[label] = time.perf_counter() - t0
        print(f"  built {label} in {builds[label]:.1f} s", flush=True)

    x0 = rest_state(robot, rail_range=tracker.rail_range)
    steps = int(round(args.duration / spec.dt))
    runs = [_Run("rti, HPIPM (MpcController)", tracker.controller, tracker, robot, reference,
                 x0, steps)]
    runs += [_Run(label, c, tracker, robot, reference, x0, steps)
             for label, c in controllers.items()]
    logging.disable(logging.WARNING)
    try:
        for k in range(steps):
            for run in runs[k % len(runs):] + runs[:k % len(runs)]:  # rotate who goes first
                run.advance(k)
    finally:
        logging.disable(logging.NOTSET)
    rows = {run.label: run.metrics() for run in runs}

    # The same C controller through the tracker's own loop (track), as the lead would hook it.
    c_tracker = Tracker(robot=robot, spec=spec, controller=controllers[DEFAULT],
                        rail_range=tracker.rail_range)
    result = track(c_tracker, reference, duration=args.duration, plant_tol=PLANT_TOL,
                   progress=False)
    tm = result.metrics()

    head = (f"{'controller':<52} {'RMS mm':>7} {'max mm':>7} {'step ms':>8} {'p95 ms':>7} "
            f"{'max ms':>7} {'call ms':>8} {'fail':>4} {'QP it':>5}  lin/cond/QP us")
    print("\n" + head + "\n" + "-" * len(head))
    for label, m in rows.items():
        parts = m.get("linearise_condense_qp_median_s")
        parts = "/".join(f"{1e6 * v:.0f}" for v in parts) if parts else "-"
        print(f"{label:<52} {1e3 * m['rms_tracking_error_m']:7.2f} "
              f"{1e3 * m['max_tracking_error_m']:7.2f} {1e3 * m['step_time_median_s']:8.3f} "
              f"{1e3 * m['step_time_p95_s']:7.3f} {1e3 * m['step_time_max_s']:7.3f} "
              f"{1e3 * m['call_median_s']:8.3f} {m['solver_failures']:4d} "
              f"{m['iterations_median']:5g}  {parts}")
    print(f"{'the default C variant through track()':<52} "
          f"{1e3 * tm['rms_tracking_error_m']:7.2f} {1e3 * tm['max_tracking_error_m']:7.2f} "
          f"{1e3 * tm['step_time_median_s']:8.3f} {1e3 * tm['step_time_p95_s']:7.3f} "
          f"{1e3 * tm['step_time_max_s']:7.3f}")
    base = rows["rti, HPIPM (MpcController)"]
    ours = rows[DEFAULT]
    ratio = ours["step_time_median_s"] / base["step_time_median_s"]
    goals = {
        "median step <= 1.0 ms": ours["step_time_median_s"] <= 1e-3,
        "at most half of the RTI tracker's (same run)": ratio <= 0.5,
        f"ahead of acados's {ACADOS_O2_MS} ms (-O2)": 1e3 * ours["step_time_median_s"]
        < ACADOS_O2_MS,
        "RMS within 0.2 mm of the tracker's": abs(ours["rms_tracking_error_m"]
                                                  - base["rms_tracking_error_m"]) <= 2e-4,
        "build under 60 s": builds[DEFAULT] < 60.0,
    }
    print(f"\nstep time ratio C / tracker: {ratio:.2f} (call from Python: "
          f"{ours['call_median_s'] / base['call_median_s']:.2f}); builds: "
          + ", ".join(f"{k.split(', ', 1)[1]}: {v:.1f} s" for k, v in builds.items())
          + (" (fresh cache)" if args.fresh else " (cache may hit)"))
    print("goals (issue 12): " + "; ".join(f"{k}: {'met' if v else 'NOT met'}"
                                           for k, v in goals.items()))
    record = {"results": rows, "track_default": tm, "builds_s": builds, "goals": goals,
              "fresh": args.fresh, "duration_s": args.duration}
    print("\n" + json.dumps(record, indent=1, default=str))


if __name__ == "__main__":
    main()
