"""Physical parameters of the robot."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

__all__ = ["PARAM_NAMES", "RobotParams"]

#: The fields of :meth:`RobotParams.to_vector`, in order: every physical quantity of the robot.
#: All of them are runtime inputs of the compiled model (the ``p`` input of its Functions); none
#: is structural. The rail range and the torque limit enter plans and controllers as bounds,
#: set at solve time; the friction coefficient only in the no-slip constraint.
PARAM_NAMES: tuple[str, ...] = (
    "shell_mass", "moving_mass", "radius", "inertia_xx", "inertia_yy", "inertia_zz",
    "gravity", "pulley_radius", "motor_damping", "rolling_damping", "rail_min", "rail_max",
    "torque_limit", "friction_coefficient",
)


def _check_finite(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={value!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{name}={value!r} must be finite")
    return v


@dataclass(frozen=True, kw_only=True)
class RobotParams:
    """Parameters of the spherical robot (seed paper, Sec. 2 and 3).

    Every field is a physical quantity in SI units. The defaults are the paper's normalised
    values (see :meth:`paper`); :meth:`prototype` gives a plausible small robot.

    Parameters
    ----------
    shell_mass : float
        ``M`` [kg]: the static mass (shell, frame, electronics, motors), centred at the
        geometric centre.
    moving_mass : float
        ``m`` [kg]: each of the four moving point masses.
    radius : float
        ``R`` [m]: the shell's radius.
    shell_inertia : tuple of 3 floats, optional
        Principal moments ``(I_xx, I_yy, I_zz)`` of the static mass about the centre, in the
        body frame [kg m^2]. Default: a homogeneous sphere, ``0.4 M R^2`` about every axis.
    gravity : float
        ``g`` [m/s^2].
    pulley_radius : float
        ``r`` [m]: the motor pulley's radius; the cable force on mass i is ``tau_i / r``.
    motor_damping : float
        ``b_m`` [N m s/rad]: viscous damping on each motor shaft (angle ``d_i / r``).
    rolling_damping : float
        ``b_r`` [N s/m]: viscous rolling resistance on the centre's velocity.
    rail_min, rail_max : float
        Range of each mass along its rail [m], ``0 <= rail_min < rail_max <= R``
        (``rail_max = R`` only for point masses on the shell, as in the paper).
    torque_limit : float
        Largest motor torque magnitude [N m].
    friction_coefficient : float
        ``mu`` [-]: Coulomb friction coefficient between shell and floor.
    """

    shell_mass: float = 1.0  # M [kg]
    moving_mass: float = 0.25  # m [kg], each of four
    radius: float = 1.0  # R [m]
    shell_inertia: tuple[float, float, float] | None = field(default=None)  # I_s [kg m^2]
    gravity: float = 9.81  # g [m/s^2]
    pulley_radius: float = 1.0  # r [m]
    motor_damping: float = 0.0  # b_m [N m s/rad]
    rolling_damping: float = 0.0  # b_r [N s/m]
    rail_min: float = 0.0  # [m]
    rail_max: float = 1.0  # [m]
    torque_limit: float = 5.0  # [N m]
    friction_coefficient: float = 0.5  # mu [-]

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "shell_inertia":
                continue
            object.__setattr__(self, f.name, _check_finite(f.name, getattr(self, f.name)))
        positive = ("shell_mass", "moving_mass", "radius", "pulley_radius", "torque_limit")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be > 0")
        nonneg = ("gravity", "motor_damping", "rolling_damping", "friction_coefficient")
        for name in nonneg:
            if getattr(self, name) < 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be >= 0")
        if not 0 <= self.rail_min < self.rail_max <= self.radius:
            raise ValueError(
                f"rail range rail_min={self.rail_min!r}, rail_max={self.rail_max!r} must satisfy "
                f"0 <= rail_min < rail_max <= radius={self.radius!r}"
            )
        inertia = self.shell_inertia
        if inertia is None:
            inertia = (0.4 * self.shell_mass * self.radius**2,) * 3
        try:
            inertia = tuple(_check_finite("shell_inertia", v) for v in inertia)
        except TypeError:
            raise ValueError(f"shell_inertia={self.shell_inertia!r} must be 3 numbers") from None
        if len(inertia) != 3 or min(inertia) <= 0:
            raise ValueError(f"shell_inertia={self.shell_inertia!r} must be 3 positive moments")
        a, b, c = inertia
        tol = 1e-12 * (a + b + c)
        if a + b < c - tol or b + c < a - tol or a + c < b - tol:
            raise ValueError(
                f"shell_inertia={inertia!r} violates the triangle inequality of principal moments"
            )
        object.__setattr__(self, "shell_inertia", inertia)

    @classmethod
    def paper(cls) -> RobotParams:
        """The seed paper's normalised values (Sec. 3) as the physics notes fix them.

        (docs/physics.md, section 1.)

        ``M = 1``, ``m = 0.25``, ``R = 1``, homogeneous shell, no damping, ``g = 9.81``,
        pulley radius 1 (torque equals cable force), rail range ``[0, R]`` (point masses; the
        paper puts mass 1 on the shell), torque limit 5, friction coefficient 0.5.
        """
        return cls()

    @classmethod
    def prototype(cls) -> RobotParams:
        """A plausible small robot in SI units.

        A 30 cm shell (R = 0.15 m) of 1.2 kg including frame, electronics and the four motors,
        with four 0.15 kg brass slugs on rails from 1 cm to 13 cm (2 cm short of the shell for
        the end stop and the pulley). The static mass is a thin shell plus a central core, so
        its inertia ``0.5 M R^2`` lies between a solid sphere (0.4) and a thin shell (0.667).
        A 1 cm pulley on a small geared motor: 0.1 N m gives 10 N of cable force. Damping is
        small: 1e-4 N m s/rad on the motor shafts, 0.05 N s/m rolling resistance on a hard
        floor; friction coefficient 0.6 (plastic shell on wood or concrete).
        """
        M, R = 1.2, 0.15
        return cls(
            shell_mass=M,
            moving_mass=0.15,
            radius=R,
            shell_inertia=(0.5 * M * R**2,) * 3,
            gravity=9.81,
            pulley_radius=0.01,
            motor_damping=1e-4,
            rolling_damping=0.05,
            rail_min=0.01,
            rail_max=0.13,
            torque_limit=0.1,
            friction_coefficient=0.6,
        )

    @classmethod
    def preset(cls, name: str) -> RobotParams:
        """The preset called ``name`` (``"paper"`` or ``"prototype"``)."""
        presets = {"paper": cls.paper, "prototype": cls.prototype}
        if name not in presets:
            raise ValueError(f"unknown preset {name!r}; allowed: {', '.join(presets)}")
        return presets[name]()

    param_names: ClassVar[tuple[str, ...]] = PARAM_NAMES

    def to_vector(self) -> np.ndarray:
        """The parameters as a vector in the order of :data:`PARAM_NAMES` (SI units)."""
        values = self.to_dict()
        ixx, iyy, izz = values.pop("shell_inertia")
        values.update(inertia_xx=ixx, inertia_yy=iyy, inertia_zz=izz)
        return np.array([float(values[n]) for n in PARAM_NAMES])

    @classmethod
    def from_vector(cls, vector: Any) -> RobotParams:
        """The inverse of :meth:`to_vector` (validated like any other construction)."""
        v = np.asarray(vector, dtype=float).ravel()
        if v.size != len(PARAM_NAMES):
            raise ValueError(f"a parameter vector has {len(PARAM_NAMES)} entries "
                             f"({', '.join(PARAM_NAMES)}), got {v.size}")
        data = dict(zip(PARAM_NAMES, v.tolist()))
        inertia = (data.pop("inertia_xx"), data.pop("inertia_yy"), data.pop("inertia_zz"))
        return cls(**data, shell_inertia=inertia)

    def replace(self, **changes: Any) -> RobotParams:
        """A copy with some fields changed (validated again)."""
        data = self.to_dict()
        data.update(changes)
        return RobotParams(**data)

    def to_dict(self) -> dict[str, Any]:
        """Every field as plain Python values, so ``RobotParams(**p.to_dict()) == p``."""
        data = asdict(self)
        data["shell_inertia"] = list(self.shell_inertia)  # type: ignore[arg-type]
        return data

    @property
    def total_mass(self) -> float:
        """``M + 4 m`` [kg]."""
        return self.shell_mass + 4 * self.moving_mass
