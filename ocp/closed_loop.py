"""A closed loop: controller, plant and measurement stepped at a fixed control rate.

Generic over the plant and the controller: the robot's own loop is in
:mod:`ocp.rolling.tracking`. The loop never stops on a failed controller step (the controller
applies its fallback and the failure is counted), and an interrupted run (Ctrl-C) returns what
it has so far, marked as stopped early.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .mpc import MpcStep

__all__ = ["LoopLog", "Progress", "run_loop"]

log = logging.getLogger(__name__)


class Progress:
    """A one-line progress bar on a terminal (silent elsewhere)."""

    def __init__(self, total: int, label: str = "", stream=None, enabled: bool | None = None):
        self.total, self.label = max(total, 1), label
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self._last = -1.0

    def update(self, done: int, extra: str = "") -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < 0.1 and done < self.total:
            return
        self._last = now
        frac = done / self.total
        bar = "#" * int(30 * frac)
        self.stream.write(f"\r{self.label} [{bar:<30}] {100 * frac:5.1f}% {extra}")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


@dataclass
class LoopLog:
    """What a closed loop recorded, time-major (rows are control periods)."""

    t: np.ndarray
    x: np.ndarray  # true plant states at the period starts, (K + 1, nx)
    u: np.ndarray  # applied controls, (K, nu)
    measured: np.ndarray  # (K, nx)
    step_time: np.ndarray  # controller time per period [s], (K,)
    iterations: np.ndarray
    success: np.ndarray
    fallback: np.ndarray
    status: list
    stopped_early: bool


def run_loop(*, x0: np.ndarray, steps: int, dt: float,
             control: Callable[[int, float, np.ndarray], MpcStep],
             plant: Callable[[np.ndarray, np.ndarray, float, float], np.ndarray],
             measure: Callable[[np.ndarray], np.ndarray],
             saturate: Callable[[np.ndarray], np.ndarray] | None = None,
             progress: Progress | None = None) -> LoopLog:
    """Run ``steps`` control periods of length ``dt``.

    Parameters
    ----------
    x0 : the plant's initial state.
    control : ``(k, t, measured_state) -> MpcStep``.
    plant : ``(x, u, t, dt) -> x_next``, the true system.
    measure : ``x -> measured state`` (noise added here).
    saturate : clips a control to its limits before it is applied.
    progress : shown while running.
    """
    xs, us, ms, times, iters, oks, fbs, status = [np.asarray(x0, float)], [], [], [], [], [], \
        [], []
    stopped = False
    try:
        for k in range(steps):
            t = k * dt
            y = measure(xs[-1])
            res = control(k, t, y)
            u = np.asarray(res.u, dtype=float)
            if saturate is not None:
                u = saturate(u)
            x_next = plant(xs[-1], u, t, dt)
            xs.append(x_next)
            us.append(u)
            ms.append(y)
            times.append(res.solve_time_s)
            iters.append(res.iterations)
            oks.append(res.success)
            fbs.append(res.fallback)
            status.append(res.status)
            if progress is not None:
                progress.update(k + 1, f"step {1e3 * res.solve_time_s:6.2f} ms")
            if not np.all(np.isfinite(x_next)):
                log.error("the plant state is not finite at t=%.3f s; stopping", t + dt)
                stopped = True
                break
    except KeyboardInterrupt:
        log.warning("interrupted after %d of %d steps; keeping what was run", len(us), steps)
        stopped = True
    finally:
        if progress is not None:
            progress.close()
    K = len(us)
    xs = xs[:K + 1]
    nu = len(us[0]) if us else 0
    return LoopLog(
        t=np.arange(K + 1) * dt, x=np.array(xs), u=np.array(us).reshape(K, nu),
        measured=np.array(ms).reshape(K, -1) if ms else np.zeros((0, len(x0))),
        step_time=np.array(times), iterations=np.array(iters, dtype=int),
        success=np.array(oks, dtype=bool), fallback=np.array(fbs, dtype=bool), status=status,
        stopped_early=stopped or K < steps)
