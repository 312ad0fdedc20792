"""The model parts of the condensed real-time iteration, as SX Functions for code generation.

Per stage the driver needs the step ``xf = F(x, u)``, its Jacobians ``A = dxf/dx`` and
``B = dxf/du``, and the Gauss-Newton blocks of the stage cost; at the end the terminal blocks.
All are built here from the :class:`~ocp.problem.Problem` of a transcription (not from its MX
NLP), so they can be generated into one C file with the solver that uses them.
"""

from __future__ import annotations

import functools
import math

import casadi as ca
import numpy as np

from ..transcription import Transcription

__all__ = ["ModelFunctions", "model_functions", "supported"]

PREFIX = "rti_"


def supported(tr: Transcription) -> None:
    """Raise ValueError unless ``tr`` is a problem the condensed iteration solves exactly."""
    pr, me = tr.problem, tr.method
    checks = [
        (me.integrator == "rk4", f"integrator={me.integrator!r} (only 'rk4')"),
        (not pr.free_time, "free_time=True (a fixed horizon is needed)"),
        (pr.least_squares, "no stage_residual/terminal_residual (Gauss-Newton needs them)"),
        (pr.stage_cost is None and pr.terminal_cost is None,
         "a stage_cost/terminal_cost (only residuals are condensed)"),
        (pr.n_path == 0 and pr.n_terminal == 0,
         "path or terminal constraints (only control bounds are allowed)"),
        (not (np.isfinite(pr.lbx).any() or np.isfinite(pr.ubx).any()),
         "state bounds (only control bounds are allowed; make them soft in the residual)"),
        (bool(np.all(pr.lbu <= pr.ubu)), "lbu > ubu"),
    ]
    for ok, what in checks:
        if not ok:
            raise ValueError(f"the condensed real-time iteration cannot take {what}")


class ModelFunctions:
    """The generated Functions and the sizes the C driver is configured with.

    Attributes
    ----------
    stage_lin : ``(x, u, p) -> (xf, A, B)``, dense, A and B column-major.
    stage_cost : ``(x, u, r, p) -> (Q, S, R, q, s)``: the Gauss-Newton blocks of
        ``dt/2 |res(x, u, r)|^2``: ``Q = J_x'J_x``, ``S = J_u'J_x``, ``R = J_u'J_u``,
        ``q = J_x'res``, ``s = J_u'res`` (J and res scaled by sqrt(dt)).
    term_cost : ``(x, r, p) -> (Q, q)`` of ``1/2 |res_N(x, r)|^2``.
    plant : ``(x0, u, dt, p) -> xf``, the same RK4 step with the step length as input.
    """

    def __init__(self, tr: Transcription):
        supported(tr)
        pr = tr.problem
        m = pr.model
        self.N, self.nx, self.nu, self.nr = pr.intervals, m.nx, m.nu, pr.n_ref
        self.dt = pr.horizon / pr.intervals
        self.substeps = tr.method.substeps
        # theta, the model's parameters, is an input of every generated Function (size 0 for
        # a model without parameters), so one compiled controller serves every design.
        self.np = pr.n_param
        self.p_default = np.zeros(self.np) if pr.param_default is None else \
            np.array(pr.param_default, dtype=float)
        nx, nu, nr = self.nx, self.nu, self.nr
        x, u, r, p = (ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("r", nr),
                      ca.SX.sym("p", self.np))

        def f(xa, ua, pa):
            return m.f(xa, ua, pa) if self.np else m.f(xa, ua)

        self.f = m.f  # the model, for the vector kernel (ocp.rk4)
        self._rhs = f
        opts = {"cse": True}

        z = ca.vertcat(x, u)
        if pr.stage_residual is not None:
            res = math.sqrt(self.dt) * ca.SX(pr.callback("stage_residual")(x, u, r, p))
        else:
            res = ca.SX(0, 1)
        J = ca.jacobian(res, z)
        Jx, Ju = J[:, :nx], J[:, nx:]
        blocks = [ca.mtimes(Jx.T, Jx), ca.mtimes(Ju.T, Jx), ca.mtimes(Ju.T, Ju),
                  ca.mtimes(Jx.T, res), ca.mtimes(Ju.T, res)]
        self.stage_cost = ca.Function(PREFIX + "stage_cost", [x, u, r, p],
                                      [ca.densify(b) for b in blocks],
                                      ["x", "u", "r", "p"], ["Q", "S", "R", "q", "s"], opts)
        if pr.terminal_residual is not None:
            resN = ca.SX(pr.callback("terminal_residual")(x, r, p))
        else:
            resN = ca.SX(0, 1)
        JN = ca.jacobian(resN, x)
        self.term_cost = ca.Function(PREFIX + "term_cost", [x, r, p],
                                     [ca.densify(ca.mtimes(JN.T, JN)),
                                      ca.densify(ca.mtimes(JN.T, resN))],
                                     ["x", "r", "p"], ["Q", "q"], opts)
        self.lbu = np.asarray(pr.lbu, float)
        self.ubu = np.asarray(pr.ubu, float)

    @functools.cached_property
    def plant(self) -> ca.Function:
        """``(x0, u, dt, p) -> xf``, the RK4 step without derivatives (for the exported
        closed loop's plant; built on first use)."""
        nx, nu = self.nx, self.nu
        x, u, p, h = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", self.np), \
            ca.SX.sym("dt")
        xh, _, _ = _rk4_chain(self._rhs, x, u, p, h, self.substeps, nx, nu, derivatives=False)
        return ca.Function(PREFIX + "plant", [x, u, h, p], [xh], ["x0", "u", "dt", "p"],
                           ["xf"], {"cse": True})

    @functools.cached_property
    def stage_lin(self) -> ca.Function:
        """``(x, u, p) -> (xf, A, B)`` as one SX expression (CasADi's scalar code, where the
        vector kernel cannot be had: 80 k instructions for the robot, built on first use)."""
        nx, nu = self.nx, self.nu
        x, u, p = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("p", self.np)
        xf, jac_x, jac_u = _rk4_chain(self._rhs, x, u, p, self.dt, self.substeps, nx, nu)
        return ca.Function(PREFIX + "stage_lin", [x, u, p],
                           [xf, ca.densify(jac_x), ca.densify(jac_u)],
                           ["x", "u", "p"], ["xf", "A", "B"], {"cse": True})

    @property
    def functions(self) -> tuple[ca.Function, ...]:
        """The Functions the driver calls, in the order they are generated."""
        return (self.stage_lin, self.stage_cost, self.term_cost)


def model_functions(tr: Transcription) -> ModelFunctions:
    """The model Functions of ``tr`` (see :class:`ModelFunctions`)."""
    return ModelFunctions(tr)


def _rk4_chain(f, x, u, p, h, substeps, nx, nu, derivatives=True):
    """RK4 with ``substeps`` sub-steps of ``h / substeps``, and ``d xf / d(x, u)`` by the chain
    rule through its stages (as :func:`ocp.integrators.rk4_step_jacobian`, here with the step
    length a constant so that the derivative in dt is not formed)."""
    xv, uv, pv = ca.SX.sym("xv", nx), ca.SX.sym("uv", nu), ca.SX.sym("pv", p.numel())
    fx = f(xv, uv, pv)
    jf = ca.Function("jf", [xv, uv, pv], [fx, ca.jacobian(fx, ca.vertcat(xv, uv))])
    hs = h / substeps
    du = ca.horzcat(ca.DM.zeros(nu, nx), ca.DM.eye(nu))
    jx = ca.horzcat(ca.DM.eye(nx), ca.DM.zeros(nx, nu))
    xk = x

    def stage(xa, ja):
        if not derivatives:
            return f(xa, u, p), None
        k, a = jf(xa, u, p)
        return k, ca.mtimes(a, ca.vertcat(ja, du))

    for _ in range(substeps):
        k1, j1 = stage(xk, jx)
        k2, j2 = stage(xk + hs / 2 * k1, None if not derivatives else jx + hs / 2 * j1)
        k3, j3 = stage(xk + hs / 2 * k2, None if not derivatives else jx + hs / 2 * j2)
        k4, j4 = stage(xk + hs * k3, None if not derivatives else jx + hs * j3)
        if derivatives:
            jx = jx + hs / 6 * (j1 + 2 * j2 + 2 * j3 + j4)
        xk = xk + hs / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    if not derivatives:
        return xk, None, None
    return xk, jx[:, :nx], jx[:, nx:]
