"""Small models that satisfy the interface ``ocp`` expects, for tests and notebooks."""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca

__all__ = ["DoubleIntegrator"]


@dataclass(frozen=True, kw_only=True)
class DoubleIntegrator:
    """A unit-mass double integrator in ``dim`` independent axes.

    State ``x = (q_1..q_dim, v_1..v_dim)`` (m, m/s), control ``u = (a_1..a_dim)`` (m/s^2),
    dynamics ``q' = v, v' = u``.

    Parameters
    ----------
    dim : int
        Number of axes, at least 1.
    """

    dim: int = 1
    f: ca.Function = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.dim, bool) or not isinstance(self.dim, int) or self.dim < 1:
            raise ValueError(f"dim={self.dim!r} is not allowed; use an int >= 1")
        x = ca.SX.sym("x", 2 * self.dim)
        u = ca.SX.sym("u", self.dim)
        xdot = ca.vertcat(x[self.dim :], u)
        object.__setattr__(self, "f", ca.Function("f", [x, u], [xdot], ["x", "u"], ["xdot"]))

    @property
    def nx(self) -> int:
        """Number of states."""
        return 2 * self.dim

    @property
    def nu(self) -> int:
        """Number of controls."""
        return self.dim

    @property
    def state_names(self) -> tuple[str, ...]:
        """State names, positions then velocities."""
        return tuple(f"q{i}" for i in range(self.dim)) + tuple(f"v{i}" for i in range(self.dim))

    @property
    def control_names(self) -> tuple[str, ...]:
        """Control names (accelerations)."""
        return tuple(f"a{i}" for i in range(self.dim))
