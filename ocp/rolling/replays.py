"""A plan's torques replayed open loop, and what the replay found: :class:`Replay`.

:func:`replay` runs them through cvodes on the model (on the plan's robot, or another);
:func:`replay_in_mujoco` through MuJoCo, an independent multibody engine, which also
reports slip and end-stop impacts. :func:`verify_plan` is either, as ``sphererobot plan
--verify`` runs it. A :class:`Replay` reads like the dict these returned before
(``r["miss_to_target_m"]``, ``"error" in r``), and saves and loads itself as JSON like every
other result.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sphererobot import RobotParams, SphereRobot

__all__ = ["Replay", "replay", "replay_in_mujoco", "verify_plan"]


@dataclass(frozen=True, kw_only=True)
class Replay(Mapping):
    """What an open-loop replay of a plan's torques found.

    Attributes
    ----------
    engine : ``"model"`` (cvodes on the model) or ``"mujoco"``.
    end_m : (x, y) where the replayed centre ended [m].
    miss_to_target_m, miss_to_plan_m : its distance from the task's end point and from the
        plan's own end [m].
    max_deviation_m : largest distance from the plan's path at the nodes [m].
    stop_reason : why the replay stopped early (a mass at a rail end), or ``None``.
    tolerance : cvodes' relative and absolute tolerance (``None`` in MuJoCo).
    slip_time_s, max_slip_speed_m_s, end_stop_impacts : MuJoCo's contact figures
        (``None`` on the model).
    error : why the replay itself failed (then the figures are ``None``), else ``None``.

    As a mapping its keys are the field names, ``error`` only when it is set (and then with
    ``engine`` alone).
    """

    engine: str = "model"
    end_m: tuple[float, float] | None = None
    miss_to_target_m: float | None = None
    miss_to_plan_m: float | None = None
    max_deviation_m: float | None = None
    stop_reason: str | None = None
    tolerance: float | None = None
    slip_time_s: float | None = None
    max_slip_speed_m_s: float | None = None
    end_stop_impacts: int | None = None
    error: str | None = None

    def _keys(self) -> list[str]:
        if self.error is not None:
            return ["engine", "error"]
        return [f.name for f in dataclasses.fields(self) if f.name != "error"]

    def __getitem__(self, key: str) -> Any:
        if key not in self._keys():
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(self._keys())

    def __len__(self) -> int:
        return len(self._keys())

    def to_json(self) -> dict:
        """The replay as a JSON object (what ``plan.json`` holds under ``verify``)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in self.items()}

    @classmethod
    def from_json(cls, data: Mapping) -> Replay:
        """The replay of :meth:`to_json` (keys it does not know are ignored)."""
        if not isinstance(data, Mapping):
            raise ValueError(f"a replay is a JSON object, not {type(data).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        kw = {k: v for k, v in data.items() if k in names}
        if kw.get("end_m") is not None:
            kw["end_m"] = tuple(float(v) for v in kw["end_m"])
        return cls(**kw)

    def save(self, path: str | Path) -> Path:
        """Write the replay as JSON (atomically); :meth:`load` reads it back."""
        from sphererobot.io import write_json

        return write_json(path, self.to_json())

    @classmethod
    def load(cls, path: str | Path) -> Replay:
        """A replay written by :meth:`save`."""
        from sphererobot.results import read_json_object

        try:
            return cls.from_json(read_json_object(Path(path)))
        except TypeError as exc:
            raise ValueError(f"{path}: not a replay ({exc})") from None


def _figures(plan, position: np.ndarray) -> dict:
    """The misses of a replayed path ``position`` (K + 1, 2) against the plan."""
    r = plan.result
    names = list(r.state_names)
    planned = r.x[:, [names.index("x"), names.index("y")]]
    n = position.shape[0]
    end = position[-1]
    return {"end_m": (float(end[0]), float(end[1])),
            "miss_to_target_m": float(np.linalg.norm(end - np.asarray(plan.task.end_point))),
            "miss_to_plan_m": float(np.linalg.norm(end - planned[-1])),
            "max_deviation_m": float(np.max(np.linalg.norm(position - planned[:n], axis=1)))}


def replay(plan, *, tol: float = 1e-12, params: RobotParams | None = None) -> Replay:
    """Replay a plan's torques open loop through a cvodes simulation and measure the miss.

    Parameters
    ----------
    plan : Plan
    tol : float
        cvodes relative and absolute tolerance.
    params : RobotParams, optional
        Replay on a robot with other parameters (default: the plan's own).
    """
    from sphererobot import simulate

    robot = SphereRobot(params or plan.robot_params, plan.orientation, floor=plan.floor)
    r = plan.result
    sim = simulate(robot, plan.start, r.u, r.t, rtol=tol, atol=tol)
    return Replay(engine="model", stop_reason=sim.stop_reason, tolerance=tol,
                  **_figures(plan, sim.position))


def replay_in_mujoco(plan) -> Replay:
    """A plan's torques replayed open loop in MuJoCo (an independent multibody engine), with
    the figures of :func:`replay` plus the slip and the end-stop impacts."""
    from sphererobot.mujoco import replay_mujoco

    r = plan.result
    floor = {"slope_deg": plan.floor.slope_deg, "heading_deg": plan.floor.heading_deg}
    rep = replay_mujoco(plan.start, r.t, r.u, plan.robot_params, **floor)
    return Replay(engine="mujoco", slip_time_s=float(rep.slip_time),
                  max_slip_speed_m_s=float(np.max(rep.slip_speed, initial=0.0)),
                  end_stop_impacts=int(rep.impacts), **_figures(plan, rep.position))


def verify_plan(plan, engine: str = "model") -> Replay:
    """:func:`replay` (``engine="model"``) or :func:`replay_in_mujoco`, with a failed replay
    of a failed plan reported in ``error`` (cvodes may give up on the torques of a plan that
    did not converge)."""
    if engine not in ("model", "mujoco"):
        raise ValueError(f"engine={engine!r} is not known; allowed: model, mujoco")
    try:
        return replay_in_mujoco(plan) if engine == "mujoco" else replay(plan)
    except RuntimeError as exc:
        if plan.success:
            raise
        return Replay(engine=engine, error=" ".join(str(exc).split()))
