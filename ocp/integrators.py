"""Discrete steps ``x0, u, p -> xf`` built once from a continuous model ``f(x, u) -> xdot``.

The step is named like ``casadi.integrator`` so the two are interchangeable: inputs ``x0``
(state), ``u`` (control, held constant), ``p`` (the step length dt in s) and ``theta`` (the
model's parameters, empty for a model ``f(x, u)``), outputs ``xf`` (the state after dt) and
``xs`` (the nx x (substeps - 1) states at the ends of the inner sub-steps, time-ordered, used
to bound the state between shooting nodes).

The robot's own ``SphereRobot.F`` is the same RK4 (the tests hold the two equal to 1e-15), built
a second time in the model because ``sphererobot`` does not import ``ocp``: the model offers a
step of its own to any user, while this one is the step of any model, with the inner states
``xs`` the transcription bounds and the chain-rule Jacobian (:func:`rk4_step_jacobian`) the
solvers use. :func:`compiled_step` gives that fast step, compiled, for one's own CasADi code;
:func:`mapped_linearisation` the step and its Jacobian on all N stages of a horizon in one
vectorised call (four stages per vector instruction), which the planner's NLP Jacobian uses.
Both run the model's compiled kernel (:mod:`ocp.rk4`: the RK4 loop and its chain rule in C,
the sub-step count and the step length as run-time arguments), built once per model;
:func:`rk4_step_jacobian` and :func:`step_linearisation` are the same computations as SX
expressions, the reference the compiled code is tested against.
"""

from __future__ import annotations

from typing import Literal

import logging

import casadi as ca

from . import rk4
from .rk4 import JACOBIAN_BLOCKS

__all__ = ["compiled_step", "make_step", "mapped_linearisation", "rk4_step_jacobian",
           "step_linearisation"]

log = logging.getLogger(__name__)

IntegratorName = Literal["rk4", "collocation"]


def n_params(f: ca.Function) -> int:
    """Number of model parameters of ``f(x, u[, theta])``."""
    return int(f.numel_in(2)) if f.n_in() == 3 else 0


def _rhs(f: ca.Function, x, u, theta):
    return f(x, u, theta) if f.n_in() == 3 else f(x, u)


def _rk4_substep(f: ca.Function, x: ca.MX, u: ca.MX, h: ca.MX, theta: ca.MX) -> ca.MX:
    """One classical Runge-Kutta step of length h with u held constant."""
    k1 = _rhs(f, x, u, theta)
    k2 = _rhs(f, x + h / 2 * k1, u, theta)
    k3 = _rhs(f, x + h / 2 * k2, u, theta)
    k4 = _rhs(f, x + h * k3, u, theta)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _collocation_substep(f: ca.Function, nx: int, nu: int) -> ca.Function:
    """A Radau-IIA (degree 3) collocation step on [0, 1] with time scaled by h."""
    x, u, h = ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("h")
    th = ca.MX.sym("theta", n_params(f))
    dae = {"x": x, "u": u, "p": ca.vertcat(h, th), "ode": h * _rhs(f, x, u, th)}
    opts = {"number_of_finite_elements": 1, "interpolation_order": 3,
            "collocation_scheme": "radau", "simplify": True}
    return ca.integrator("colloc", "collocation", dae, 0.0, 1.0, opts)


def make_step(f: ca.Function, nx: int, nu: int, integrator: IntegratorName = "rk4",
              substeps: int = 1, *, theta_differentiable: bool = True) -> ca.Function:
    """Build the discrete step of length ``p`` made of ``substeps`` equal sub-steps.

    Parameters
    ----------
    f : casadi.Function
        Continuous dynamics ``(x, u) -> xdot`` or ``(x, u, theta) -> xdot``.
    nx, nu : int
        State and control sizes.
    integrator : {"rk4", "collocation"}
        Explicit RK4 (expandable to SX), or Radau collocation solved by a rootfinder (MX only).
    substeps : int
        Number of sub-steps per step, >= 1.
    theta_differentiable : bool
        ``False`` marks ``theta`` as a parameter CasADi does not differentiate by (derivatives
        by it are zero), as for the compiled step whose Jacobian leaves those columns out.

    Returns
    -------
    casadi.Function
        ``F(x0, u, p, theta) -> (xf, xs)``, an MX graph calling ``f``.
    """
    x0, u, p = ca.MX.sym("x0", nx), ca.MX.sym("u", nu), ca.MX.sym("p")
    theta = ca.MX.sym("theta", n_params(f))
    h = p / substeps
    colloc = _collocation_substep(f, nx, nu) if integrator == "collocation" else None
    xk, inner = x0, []
    for j in range(substeps):
        xk = _rk4_substep(f, xk, u, h, theta) if colloc is None else colloc(
            x0=xk, u=u, p=ca.vertcat(h, theta))["xf"]
        if j < substeps - 1:
            inner.append(xk)
    xs = ca.horzcat(*inner) if inner else ca.MX(nx, 0)
    opts = {} if theta_differentiable else {"is_diff_in": [True, True, True, False]}
    return ca.Function("F", [x0, u, p, theta], [xk, xs], ["x0", "u", "p", "theta"],
                       ["xf", "xs"], opts)


def rk4_step_jacobian(f: ca.Function, nx: int, nu: int, substeps: int = 1) -> ca.Function:
    """The Jacobian of the RK4 step of :func:`make_step`, by the chain rule through its stages.

    Propagating ``d x / d(x0, u, p)`` through the eight (for two sub-steps) evaluations of
    ``f`` with ``f``'s own Jacobian takes about half the operations of differentiating the
    whole step as one expression (83 k against 148 k SX instructions on the robot), which is
    what the solvers evaluate at every iteration. Named and laid out as ``F.jacobian()`` of
    the step with ``theta`` not differentiable (``jac_F``: inputs ``x0, u, p, theta, out_xf,
    out_xs``), with the same sparsity: the model parameters are parameters of every NLP built
    on it, so their columns (16 for the robot, 40 % more work) are left out.
    """
    n_th = n_params(f)
    x, u, p = ca.SX.sym("x0", nx), ca.SX.sym("u", nu), ca.SX.sym("p")
    th = ca.SX.sym("theta", n_th)
    xv, uv, thv = ca.SX.sym("x", nx), ca.SX.sym("uu", nu), ca.SX.sym("th", n_th)
    fx = _rhs(f, xv, uv, thv)
    jf = ca.Function("jf", [xv, uv, thv], [fx, ca.jacobian(fx, ca.vertcat(xv, uv))])
    nz = nx + nu + 1
    e_p = ca.DM.zeros(1, nz)
    e_p[nz - 1] = 1.0
    du = ca.horzcat(ca.DM.zeros(nu, nx), ca.DM.eye(nu), ca.DM.zeros(nu, 1))
    h = p / substeps
    dh = e_p / substeps  # d h / d(x0, u, p)

    def stage(xa, jxa):
        k, a = jf(xa, u, th)
        return k, ca.mtimes(a, ca.vertcat(jxa, du))

    xk = x
    jx = ca.horzcat(ca.DM.eye(nx), ca.DM.zeros(nx, nu + 1))
    inner_x, inner_j = [], []
    for j in range(substeps):
        k1, j1 = stage(xk, jx)
        k2, j2 = stage(xk + h / 2 * k1, jx + h / 2 * j1 + 0.5 * ca.mtimes(k1, dh))
        k3, j3 = stage(xk + h / 2 * k2, jx + h / 2 * j2 + 0.5 * ca.mtimes(k2, dh))
        k4, j4 = stage(xk + h * k3, jx + h * j3 + ca.mtimes(k3, dh))
        incr = (k1 + 2 * k2 + 2 * k3 + k4) / 6
        jx = jx + h / 6 * (j1 + 2 * j2 + 2 * j3 + j4) + ca.mtimes(incr, dh)
        xk = xk + h * incr
        if j < substeps - 1:
            inner_x.append(xk)
            inner_j.append(jx)
    reference = make_step(f, nx, nu, "rk4", substeps,
                          theta_differentiable=False).expand().jacobian()
    n_inner = substeps - 1
    js = ca.vertcat(*inner_j) if inner_j else ca.SX(0, nz)
    # vec(xs) stacks the inner states one after the other, as the rows above do.
    outs = []
    for blk in (jx, js):
        outs += [blk[:, 0:nx], blk[:, nx:nx + nu], blk[:, nx + nu:nz],
                 ca.SX(blk.size1(), n_th)]  # no columns for theta (not differentiable)
    outs = [ca.project(o, reference.sparsity_out(i)) for i, o in enumerate(outs)]
    out_xf = ca.SX.sym("out_xf", nx)
    out_xs = ca.SX.sym("out_xs", nx, n_inner)
    return ca.Function(reference.name(), [x, u, p, th, out_xf, out_xs], outs,
                       reference.name_in(), reference.name_out())


def compiled_step(model, substeps: int = 2) -> ca.Function:
    """The RK4 step of ``model`` compiled to C with its chain-rule Jacobian, as the solvers use it.

    For one's own CasADi problems (``casadi.Opti``, ``nlpsol``): calls on symbols are calls of
    the compiled library, and so are their first derivatives, which is what makes the toolkit's
    planner fast (about 10 times faster than calling the model's own ``F`` inside ``Opti`` on
    the robot). There are no second derivatives: use a Gauss-Newton Hessian
    (``notebooks/04_your_own_casadi``) or IPOPT's ``hessian_approximation="limited-memory"``.

    Parameters
    ----------
    model : an object with ``f`` (``(x, u)`` or ``(x, u, theta) -> xdot``), ``nx`` and ``nu``,
        as :class:`sphererobot.SphereRobot`.
    substeps : RK4 sub-steps per step, >= 1.

    Returns
    -------
    casadi.Function
        ``F(x0, u, p, theta) -> (xf, xs)``: ``p`` the step length [s], ``theta`` the model's
        parameters (``model.p_default`` for the model's own); ``xf`` the state after ``p``,
        ``xs`` the inner sub-steps' states. The model's kernel (:mod:`ocp.rk4`) is compiled
        once and cached (:mod:`ocp.compile`); another sub-step count only links a small
        interface. The interpreted step, with a warning, where no C compiler is found.
    """
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ValueError(f"substeps={substeps!r} must be an integer >= 1")
    for name in ("f", "nx", "nu"):
        if not hasattr(model, name):
            raise ValueError(f"model has no {name!r}; a model offers f, nx and nu")
    step = make_step(model.f, model.nx, model.nu, "rk4", substeps, theta_differentiable=False)
    return rk4.compiled_step(step, model.f, model.nx, model.nu, substeps)


def step_linearisation(f: ca.Function, nx: int, nu: int, substeps: int = 1) -> ca.Function:
    """The RK4 step and its Jacobian in one SX Function.

    ``(x0, u, p, theta) -> (xf, xs, *J)`` with ``J`` the non-empty blocks of
    :func:`rk4_step_jacobian` (:data:`JACOBIAN_BLOCKS`, same sparsity and names), common
    subexpressions shared between the step and its derivative.
    """
    step = make_step(f, nx, nu, "rk4", substeps, theta_differentiable=False).expand()
    jac = rk4_step_jacobian(f, nx, nu, substeps)
    ins = [ca.SX.sym(step.name_in(i), step.sparsity_in(i)) for i in range(4)]
    xf, xs = step(*ins)
    blocks = jac(*ins, xf, xs)
    return ca.Function("lin_F", ins, [xf, xs, *(blocks[j] for j in JACOBIAN_BLOCKS)],
                       step.name_in(), ["xf", "xs", *(jac.name_out(j) for j in JACOBIAN_BLOCKS)],
                       {"cse": True})


def mapped_linearisation(f: ca.Function, nx: int, nu: int, substeps: int,
                         n: int) -> ca.Function | None:
    """:func:`step_linearisation` on ``n`` stages in one compiled call (:mod:`ocp.rk4`).

    ``(X, U, P, theta) -> (XF, XS, *J)``: ``X`` nx x n, ``U`` nu x n, ``P`` 1 x n (each
    stage's step length), ``theta`` the shared parameters; outputs side by side per stage as
    ``step_linearisation(...).map(n)`` gives them. Four stages per vector instruction, from
    the model's kernel (compiled once per model; a new ``n`` or sub-step count links an
    interface of its own in a fraction of a second). ``None`` when the model has an operation
    without a vector form or the compiler fails (one warning; the caller uses the scalar
    compiled Jacobian).
    """
    step = make_step(f, nx, nu, "rk4", substeps, theta_differentiable=False)
    return rk4.mapped_linearisation(step, f, nx, nu, substeps, n)
