"""The estimation benchmark of issue 11: MPC on estimated states, and identification.

Run: ``python benchmarks/estimation.py [--duration 10] [--out DIR]``.

The reference scenario of ``benchmarks/mpc.py``: paper preset, 20 Hz, N = 20, the plant off
by 10 % (``mismatched(params, 0.1)``), ``benchmark_path()`` (ramp to 0.4 m/s, straight, then a
circle of radius 0.6 m), 10 s. The controller is given: the true state; the EKF's estimate
from the IMU and the encoders at 100 Hz plus a position fix at 10 Hz (1 cm noise); the MHE's
(window 10 samples, one Gauss-Newton iteration per control step) from the same sensors; the
EKF's without the position fix (odometry: x, y drift). Sensor noise: ``SensorSpec()``'s
defaults (the ADIS16448 figures, see ``sphererobot.sensors``). Estimator time is the wall
time of processing the five sensor samples of a control period.

Then identification (``ocp.rolling.identification``): moving mass and shell inertia fitted to
a 20 s run of the built-in excitation plan with the default sensor noise.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import numpy as np

from ocp.rolling.estimation import build_robot_estimator, track_estimated
from ocp.rolling.references import benchmark_path
from ocp.rolling.tracking import TrackingSpec, build_tracker, mismatched
from sphererobot import RobotParams, SphereRobot
from sphererobot.sensors import SensorSpec

HEAD = ("rms track mm", "rms pos mm", "final pos mm", "final 1-sigma mm", "rms att deg",
        "rms vel mm/s", "est median ms", "est p95 ms", "mpc median ms")


def run_estimation(duration: float, out: Path | None) -> dict:
    robot = SphereRobot(RobotParams.paper(), "quaternion")
    tracker = build_tracker(robot, TrackingSpec(intervals=20, dt=0.05, substeps=2,
                                                rail_range=(0.01, 0.9), torque_limit=5.0))
    plant = mismatched(robot.params, 0.1)
    with_fix = SensorSpec(position_rate_hz=10.0)
    without = SensorSpec()
    t0 = time.perf_counter()
    est_fix = build_robot_estimator(robot, with_fix)
    est_nofix = build_robot_estimator(robot, without)
    print(f"  built the estimators in {time.perf_counter() - t0:.1f} s", flush=True)
    cases = [("truth feedback", "truth", est_fix), ("EKF, IMU + encoders + 10 Hz fix", "ekf",
             est_fix), ("MHE, IMU + encoders + 10 Hz fix", "mhe", est_fix),
             ("EKF, IMU + encoders, no fix", "ekf", est_nofix)]
    rows = {}
    for label, kind, est in cases:
        t0 = time.perf_counter()
        r = track_estimated(tracker, benchmark_path(), duration=duration, estimator=kind,
                            robot_estimator=est, plant_params=plant, progress=False)
        m = r.metrics()
        rows[label] = m
        print(f"  ran {label} in {time.perf_counter() - t0:.1f} s", flush=True)
        if out is not None:
            from ocp.rolling.estimation_plots import save_estimation_figure

            out.mkdir(parents=True, exist_ok=True)
            tag = "fix" if est is est_fix else "nofix"
            save_estimation_figure(r, out / f"estimation_{kind}_{tag}.png")
    return rows


def print_table(rows: dict) -> None:
    print(f"{'':34s}" + "".join(f"{h:>16s}" for h in HEAD))
    for label, m in rows.items():
        vals = (1e3 * m["rms_tracking_error_m"], 1e3 * m["rms_position_error_m"],
                1e3 * m["final_position_error_m"], 1e3 * m["final_position_std_m"],
                np.degrees(m["rms_orientation_error_rad"]), 1e3 * m["rms_velocity_error_mps"],
                1e3 * m["estimator_time_median_s"], 1e3 * m["estimator_time_p95_s"],
                1e3 * m["step_time_median_s"])
        print(f"{label:34s}" + "".join(f"{v:16.3f}" for v in vals))


def run_identification(duration: float = 20.0) -> None:
    """Moving mass +8 %, inertia -7 % against the nominal model; the fit starts nominal."""
    from ocp.rolling.identification import ExcitationPlan, identify, record_excitation

    robot = SphereRobot(RobotParams.paper(), "quaternion")
    if robot.f.n_in() < 3:
        print("  (needs the model's parameters as an input)")
        return
    p = robot.params
    true = p.replace(moving_mass=p.moving_mass * 1.08,
                     shell_inertia=[v * 0.93 for v in p.shell_inertia])
    t0 = time.perf_counter()
    run, truth = record_excitation(robot, ExcitationPlan(duration=duration), plant_params=true,
                                   seed=1)
    t1 = time.perf_counter()
    res = identify(robot, run, fit=("moving_mass", "shell_inertia"))
    t2 = time.perf_counter()
    f = res.fit
    print(f"  logged {run.t.size} samples in {t1 - t0:.1f} s ({truth['impacts']} end-stop "
          f"impacts); fitted in {t2 - t1:.1f} s ({f.iterations} iterations, {f.status}), "
          f"residual RMS {f.residual_rms:.3f}")
    print(f"  {'parameter':16s}{'start':>12s}{'truth':>12s}{'estimate':>14s}{'std':>12s}"
          f"{'error %':>12s}{'error/std':>12s}")
    for name, value in (("moving_mass", true.moving_mass),
                        ("shell_inertia", true.shell_inertia[0])):
        i = f.names.index(name)
        e, s_, s0 = f.estimate[i], f.std[i], f.initial[i]
        print(f"  {name:16s}{s0:12.6g}{value:12.6g}{e:14.8g}{s_:12.3g}"
              f"{100 * (e - value) / value:12.5f}{(e - value) / s_:12.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--out", type=Path, default=None, help="write the figures here")
    ap.add_argument("--no-identification", action="store_true")
    args = ap.parse_args()
    logging.disable(logging.WARNING)
    print("MPC on estimated states (reference scenario, plant off by 10 %):")
    print_table(run_estimation(args.duration, args.out))
    if not args.no_identification:
        print("\nIdentification (20 s excitation run, default sensor noise):")
        run_identification()


if __name__ == "__main__":
    main()
