"""Discrete steps ``x0, u, p -> xf`` built once from a continuous model ``f(x, u) -> xdot``.

The step is named like ``casadi.integrator`` so the two are interchangeable: inputs ``x0``
(state), ``u`` (control, held constant) and ``p`` (the step length dt in s), outputs ``xf`` (the
state after dt) and ``xs`` (the nx x (substeps - 1) states at the ends of the inner sub-steps,
time-ordered, used to bound the state between shooting nodes).
"""

from __future__ import annotations

from typing import Literal

import casadi as ca

__all__ = ["make_step"]

IntegratorName = Literal["rk4", "collocation"]


def _rk4_substep(f: ca.Function, x: ca.MX, u: ca.MX, h: ca.MX) -> ca.MX:
    """One classical Runge-Kutta step of length h with u held constant."""
    k1 = f(x, u)
    k2 = f(x + h / 2 * k1, u)
    k3 = f(x + h / 2 * k2, u)
    k4 = f(x + h * k3, u)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _collocation_substep(f: ca.Function, nx: int, nu: int) -> ca.Function:
    """A Radau-IIA (degree 3) collocation step on [0, 1] with time scaled by p = h."""
    x, u, h = ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("h")
    dae = {"x": x, "u": u, "p": h, "ode": h * f(x, u)}
    opts = {"number_of_finite_elements": 1, "interpolation_order": 3,
            "collocation_scheme": "radau", "simplify": True}
    return ca.integrator("colloc", "collocation", dae, 0.0, 1.0, opts)


def make_step(f: ca.Function, nx: int, nu: int, integrator: IntegratorName = "rk4",
              substeps: int = 1) -> ca.Function:
    """Build the discrete step of length ``p`` made of ``substeps`` equal sub-steps.

    Parameters
    ----------
    f : casadi.Function
        Continuous dynamics ``(x, u) -> xdot``.
    nx, nu : int
        State and control sizes.
    integrator : {"rk4", "collocation"}
        Explicit RK4 (expandable to SX), or Radau collocation solved by a rootfinder (MX only).
    substeps : int
        Number of sub-steps per step, >= 1.

    Returns
    -------
    casadi.Function
        ``F(x0, u, p) -> (xf, xs)``, an MX graph calling ``f``.
    """
    x0, u, p = ca.MX.sym("x0", nx), ca.MX.sym("u", nu), ca.MX.sym("p")
    h = p / substeps
    colloc = _collocation_substep(f, nx, nu) if integrator == "collocation" else None
    xk, inner = x0, []
    for j in range(substeps):
        xk = _rk4_substep(f, xk, u, h) if colloc is None else colloc(x0=xk, u=u, p=h)["xf"]
        if j < substeps - 1:
            inner.append(xk)
    xs = ca.horzcat(*inner) if inner else ca.MX(nx, 0)
    return ca.Function("F", [x0, u, p], [xk, xs], ["x0", "u", "p"], ["xf", "xs"])
