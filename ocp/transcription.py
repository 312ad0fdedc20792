"""Multiple-shooting transcription of a :class:`~ocp.problem.Problem` into a parametric NLP.

Layout (stage-wise, so HPIPM and fatrop can see the optimal-control structure)::

    w = [x_0, (T_0), u_0, x_1, (T_1), u_1, ..., x_N, (T_N)]
    p = [x0 (nx), r_0, ..., r_N (n_ref each), theta (the model's parameters)]
    g = [gap_0, x_0 - x0, h(x_0, u_0), sub_0,  gap_1, h_1, sub_1, ...,  h_N(x_N, r_N)]

with ``gap_k = x_{k+1} - F(x_k, u_k, dt)`` and ``sub_k`` the bounded components of the states
at the inner sub-steps of F (``bound_substeps``), then the problem's ``substep_constraints`` at
those states. With ``free_time`` the horizon is carried as a
constant extra state T_k (``T_{k+1} - T_k = 0`` is part of the gap), not as one variable at
the end of w: a single T would couple every stage and break the banded structure that HPIPM
and fatrop rely on. The stage cost is integrated by the rectangle rule ``dt * l(x_k, u_k, r_k)``.

The model's parameters ``theta`` are NLP parameters, so one transcription serves every
parameter set, and the bounds (rail ranges, torque limits) can be set anew for each solve
(:meth:`Transcription.bounds`) without rebuilding anything.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal

import casadi as ca
import numpy as np

from .compile import stored_function
from .integrators import JACOBIAN_BLOCKS, compiled_step, make_step, mapped_linearisation
from .problem import Problem

__all__ = ["MultipleShooting", "Transcription", "transcribe"]

_INTEGRATORS = ("rk4", "collocation")


def _frozen(a: Any, dtype: Any = float) -> np.ndarray:
    arr = np.array(a, dtype=dtype)
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, kw_only=True)
class MultipleShooting:
    """Options of the multiple-shooting transcription.

    Parameters
    ----------
    integrator : {"rk4", "collocation"}
        Step over one interval: explicit RK4, or Radau-IIA collocation (degree 3) solved by a
        rootfinder inside the step (that one cannot be expanded to SX: needs ``expand=False``).
    substeps : int
        Integrator sub-steps per shooting interval, >= 1.
    bound_substeps : bool
        Also impose the finite state bounds at the inner sub-step states, so the trajectory
        stays inside its bounds between nodes, not only at them.
    expand : bool
        Expand the NLP to SX when the solver is built (faster evaluation).
    compiled : bool
        Compile the discrete step and its Jacobian to C (cached between runs, see
        :mod:`ocp.compile`) and keep the NLP an MX graph that calls them; ``expand`` is then
        ignored. About ten times faster Jacobians on large models; the exact Hessian of a
        compiled step is not available (use a Gauss-Newton Hessian).
    vectorised : bool
        With ``compiled``: the NLP Jacobian takes the steps and their Jacobians of all stages
        from one generated C call on vectors of four stages
        (:func:`~ocp.integrators.mapped_linearisation`; 2.8x faster on the robot, compiled
        once per model and sub-step count, about 14 s); ``False`` maps the scalar compiled
        Jacobian over the stages.
    """

    integrator: Literal["rk4", "collocation"] = "rk4"
    substeps: int = 2
    bound_substeps: bool = True
    expand: bool = True
    compiled: bool = False
    vectorised: bool = True

    def __post_init__(self) -> None:
        if self.integrator not in _INTEGRATORS:
            raise ValueError(f"integrator={self.integrator!r} is not allowed; "
                             f"choose one of {_INTEGRATORS}")
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, int) \
                or self.substeps < 1:
            raise ValueError(f"substeps={self.substeps!r} is not allowed; use an int >= 1")
        for name in ("bound_substeps", "expand", "compiled", "vectorised"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}={getattr(self, name)!r} is not allowed; use a bool")
        if self.integrator == "collocation" and self.compiled:
            raise ValueError("compiled=True is not allowed with integrator='collocation'")
        if self.integrator == "collocation" and self.expand:
            raise ValueError("expand=True is not allowed with integrator='collocation' (its "
                             "rootfinder has no SX form); pass expand=False")


@dataclass(frozen=True, kw_only=True, eq=False)
class Transcription:
    """The NLP ``min f(w, p) s.t. lbw <= w <= ubw, lbg <= g(w, p) <= ubg`` and its layout.

    Built by :func:`transcribe`; do not construct directly. Arrays are read-only.

    Attributes
    ----------
    problem, method : Problem, MultipleShooting
        What was transcribed, and how.
    nlp : dict
        ``{"x": w, "p": p, "f": f, "g": g}`` as MX, for ``casadi.nlpsol``.
    step : casadi.Function
        The discrete step ``F(x0, u, p=dt) -> (xf, xs)``.
    lbw, ubw, lbg, ubg : numpy.ndarray
        Bounds of w and g (x0 enters through ``g``, so these never change between solves).
    equality : numpy.ndarray of bool
        Which rows of g are equalities (``lbg == ubg``), for fatrop.
    x_index, u_index : numpy.ndarray of int
        (N+1, nx) and (N, nu) positions of x_k and u_k in w.
    t_index : numpy.ndarray of int or None
        (N+1,) positions of the horizon copies T_k in w (free time only).
    stage_nx, stage_nu, stage_ng : tuple of int
        Per-stage structure (length N+1) as HPIPM wants it (``stage_nu[N] == 0``).
    residual_size : int
        Length of the stacked least-squares residual (0 without residuals).
    """

    problem: Problem
    method: MultipleShooting
    nlp: dict
    step: ca.Function
    f_other: ca.MX
    residual_expr: ca.MX
    lbw: np.ndarray
    ubw: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    equality: np.ndarray
    x_index: np.ndarray
    u_index: np.ndarray
    t_index: np.ndarray | None
    stage_nx: tuple[int, ...]
    stage_nu: tuple[int, ...]
    stage_ng: tuple[int, ...]
    residual_size: int
    explicit_jac_g: ca.Function | None = None
    bounded_substeps: np.ndarray | None = None

    @property
    def nw(self) -> int:
        """Number of decision variables."""
        return self.lbw.size

    @property
    def ng(self) -> int:
        """Number of constraints."""
        return self.lbg.size

    @property
    def np(self) -> int:
        """Number of parameters, nx + (N+1) n_ref + n_param."""
        pr = self.problem
        return pr.model.nx + (pr.intervals + 1) * pr.n_ref + pr.n_param

    def bounds(self, *, lbx=None, ubx=None, lbu=None, ubu=None, lbg=None,
               ubg=None) -> dict[str, np.ndarray]:
        """``lbw, ubw, lbg, ubg`` for other state, control or path bounds than the problem's.

        Each argument is shaped as the :class:`~ocp.problem.Problem` field of the same name
        (``lbg, ubg`` per node or for every node); ``None`` keeps the problem's. The states
        bounded at the sub-steps stay those with finite bounds in the problem.
        """
        pr = self.problem
        nx, nu = pr.model.nx, pr.model.nu

        def vec(name, value, default, n):
            if value is None:
                return default
            arr = np.asarray(value, dtype=float).ravel()
            if arr.shape != (n,) or np.isnan(arr).any():
                raise ValueError(f"{name} must be {n} numbers (no NaN), got shape {arr.shape}")
            return arr

        lbx, ubx = vec("lbx", lbx, pr.lbx, nx), vec("ubx", ubx, pr.ubx, nx)
        lbu, ubu = vec("lbu", lbu, pr.lbu, nu), vec("ubu", ubu, pr.ubu, nu)
        for lo, hi, name in ((lbx, ubx, "x"), (lbu, ubu, "u")):
            if (lo > hi).any():
                raise ValueError(f"lb{name} > ub{name} at indices "
                                 f"{np.flatnonzero(lo > hi).tolist()}")
        path = pr.path_bounds()
        if lbg is not None or ubg is not None:
            shape = (pr.intervals, pr.n_path)
            path = tuple(np.broadcast_to(np.asarray(v if v is not None else d, dtype=float),
                                         shape) for v, d in ((lbg, path[0]), (ubg, path[1])))
        lbw, ubw, lbg_a, ubg_a = _nlp_bounds(pr, self.method, self.x_index, self.u_index,
                                             self.t_index, lbx, ubx, lbu, ubu, path,
                                             self.bounded_substeps)
        return {"lbw": lbw, "ubw": ubw, "lbg": lbg_a, "ubg": ubg_a}

    # --- NLP functions for solvers and real-time iterations (MX; expand them if wanted) ---
    @cached_property
    def f_function(self) -> ca.Function:
        """``nlp_f(x, p) -> f``."""
        return ca.Function("nlp_f", [self.nlp["x"], self.nlp["p"]], [self.nlp["f"]],
                           ["x", "p"], ["f"])

    @cached_property
    def g_function(self) -> ca.Function:
        """``nlp_g(x, p) -> g``, gaps and constraints in stage order."""
        return ca.Function("nlp_g", [self.nlp["x"], self.nlp["p"]], [self.nlp["g"]],
                           ["x", "p"], ["g"])

    @cached_property
    def jac_g_function(self) -> ca.Function:
        """``nlp_jac_g(x, p) -> (g, jac_g_x)``."""
        if self.explicit_jac_g is not None:
            return self.explicit_jac_g
        w, p, g = self.nlp["x"], self.nlp["p"], self.nlp["g"]
        return ca.Function("nlp_jac_g", [w, p], [g, ca.jacobian(g, w)],
                           ["x", "p"], ["g", "jac_g_x"])

    @cached_property
    def grad_f_function(self) -> ca.Function:
        """``nlp_grad_f(x, p) -> (f, grad_f_x)``."""
        w, p, f = self.nlp["x"], self.nlp["p"], self.nlp["f"]
        return ca.Function("nlp_grad_f", [w, p], [f, ca.gradient(f, w)],
                           ["x", "p"], ["f", "grad_f_x"])

    @cached_property
    def residual_function(self) -> ca.Function:
        """``nlp_res(x, p) -> (res, jac_res_x)``: f = 1/2 |res|^2 + (the non-least-squares rest)."""
        w, p, r = self.nlp["x"], self.nlp["p"], self.residual_expr
        return ca.Function("nlp_res", [w, p], [r, ca.jacobian(r, w)],
                           ["x", "p"], ["res", "jac_res_x"])

    @cached_property
    def hess_gauss_newton(self) -> ca.Function:
        """``nlp_hess_l(x, p, lam_f, lam_g) -> triu_hess_gamma_x_x``, Gauss-Newton.

        ``lam_f (J'J + hess f_other)`` with J the residual Jacobian: exact for the
        least-squares part up to the residual curvature, exact for the rest of the cost,
        and constraint curvature dropped.
        """
        w, p = self.nlp["x"], self.nlp["p"]
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", self.ng)
        jac = ca.jacobian(self.residual_expr, w)
        hess = ca.mtimes(jac.T, jac) + ca.hessian(self.f_other, w)[0]
        return ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [ca.triu(lam_f * hess)],
                           ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])

    # --- packing ---
    def bound_vectors(self, bounds=None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(lbw, ubw, lbg, ubg)``: the transcription's, with those of ``bounds`` (a mapping
        with any of these keys, e.g. from :meth:`bounds`) in their place, checked."""
        out = {k: getattr(self, k) for k in ("lbw", "ubw", "lbg", "ubg")}
        if bounds is not None:
            unknown = set(bounds) - set(out)
            if unknown:
                raise ValueError(f"unknown bounds {sorted(unknown)}; allowed: lbw, ubw, lbg, ubg")
            for key in bounds:
                arr = np.asarray(bounds[key], dtype=float).ravel()
                n = self.nw if key.endswith("w") else self.ng
                if arr.shape != (n,):
                    raise ValueError(f"bounds[{key!r}] must have {n} entries, got {arr.size}")
                out[key] = arr
        return out["lbw"], out["ubw"], out["lbg"], out["ubg"]

    def model_parameters(self, theta=None) -> np.ndarray:
        """The model parameters checked: ``theta`` or the model's ``p_default``."""
        pr = self.problem
        if theta is None:
            if pr.n_param and pr.param_default is None:
                raise ValueError(f"the model has {pr.n_param} parameters and no p_default: "
                                 "pass params")
            return np.zeros(0) if not pr.n_param else np.array(pr.param_default)
        th = np.asarray(theta, dtype=float).ravel()
        if th.shape != (pr.n_param,) or not np.isfinite(th).all():
            raise ValueError(f"params must be {pr.n_param} finite values, got shape "
                             f"{th.shape}")
        return th

    def parameters(self, x0: np.ndarray, refs: np.ndarray | None = None,
                   theta: np.ndarray | None = None) -> np.ndarray:
        """Stack x0 (nx,), refs (N+1, n_ref) and the model parameters into p.

        refs of shape (n_ref,) are held over the horizon; ``theta`` defaults to the model's
        ``p_default``.
        """
        pr = self.problem
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (pr.model.nx,):
            raise ValueError(f"x0 has shape {x0.shape}; ({pr.model.nx},) is required")
        if not np.isfinite(x0).all():
            raise ValueError(f"x0={x0.tolist()} is not finite")
        th = self.model_parameters(theta)
        if pr.n_ref == 0:
            if refs is not None and np.size(refs) != 0:
                raise ValueError(f"refs given with shape {np.shape(refs)} but n_ref=0")
            return np.concatenate([x0, th])
        if refs is None:
            raise ValueError(f"refs are required: the problem has n_ref={pr.n_ref}")
        refs = np.asarray(refs, dtype=float)
        if refs.shape == (pr.n_ref,):
            refs = np.broadcast_to(refs, (pr.intervals + 1, pr.n_ref))
        if refs.shape != (pr.intervals + 1, pr.n_ref):
            raise ValueError(f"refs has shape {refs.shape}; ({pr.intervals + 1}, {pr.n_ref}) "
                             f"or ({pr.n_ref},) is required")
        if not np.isfinite(refs).all():
            raise ValueError("refs contain NaN or inf")
        return np.concatenate([x0, refs.ravel(), th])

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """Split w into x (N+1, nx), u (N, nu) and the horizon T (s)."""
        w = np.asarray(w, dtype=float).ravel()
        T = float(w[self.t_index[0]]) if self.t_index is not None else self.problem.horizon
        return w[self.x_index], w[self.u_index], T

    def pack(self, x: np.ndarray, u: np.ndarray, T: float | None = None) -> np.ndarray:
        """Inverse of :meth:`unpack`; T defaults to the problem's horizon."""
        w = np.empty(self.nw)
        w[self.x_index] = x
        w[self.u_index] = u
        if self.t_index is not None:
            w[self.t_index] = self.problem.horizon if T is None else T
        return w

    def initial_guess(self, x0: np.ndarray, x_target: np.ndarray | None = None,
                      T: float | None = None) -> np.ndarray:
        """States linearly interpolated from x0 to x_target (default x0), zero controls."""
        x0 = np.asarray(x0, dtype=float)
        x1 = x0 if x_target is None else np.asarray(x_target, dtype=float)
        s = np.linspace(0.0, 1.0, self.problem.intervals + 1)[:, None]
        u = np.zeros((self.problem.intervals, self.problem.model.nu))
        return self.pack((1 - s) * x0 + s * x1, u, T)


def transcribe(problem: Problem, method: MultipleShooting | None = None) -> Transcription:
    """Transcribe ``problem`` by multiple shooting; see the module docstring for the layout.

    Parameters
    ----------
    problem : Problem
        The continuous problem.
    method : MultipleShooting, optional
        Transcription options (defaults: RK4, 2 sub-steps, bounded sub-steps).

    Returns
    -------
    Transcription
        The parametric NLP, its bounds and its layout.
    """
    method = MultipleShooting() if method is None else method
    if not isinstance(problem, Problem) or not isinstance(method, MultipleShooting):
        raise ValueError("transcribe takes a Problem and a MultipleShooting")
    pr, m = problem, problem.model
    N, nx, nu, nr, ft, nth = pr.intervals, m.nx, m.nu, pr.n_ref, pr.free_time, pr.n_param
    nxa = nx + int(ft)  # stage state size: x_k and, with free time, T_k
    ns = nxa + nu
    nw = N * ns + nxa
    lay = _Layout(nx=nx, nxa=nxa, ns=ns, nr=nr, N=N, ft=ft, horizon=pr.horizon)

    w = ca.MX.sym("w", nw)
    p = ca.MX.sym("p", nx + (N + 1) * nr + nth)
    xa, X, U, R, Tk, dt_row, th = lay.split(w, p)
    dt = dt_row if ft else ca.MX(pr.horizon / N)  # per stage with free time, else one value
    T_total = Tk[0, N] if ft else ca.MX(pr.horizon)

    # The compiled step is not differentiated by theta: its Jacobian leaves those columns out.
    step = make_step(m.f, nx, nu, method.integrator, method.substeps,
                     theta_differentiable=not method.compiled)
    if method.compiled:
        step = compiled_step(m, method.substeps)
    # A serial map: CasADi's thread map starts threads at every call, and with the stage
    # Jacobians at about 80 us each that made the NLP Jacobian slower, not faster (measured).
    xf, xs = step.map(N)(X[:, :N], U, dt_row, th)
    h = _sx_function("h", pr.path_constraint_function(), nx, nu, nr, nth) if pr.n_path \
        else None
    hN = _sx_function("hN", pr.callback("terminal_constraints"), nx, nr, nth) \
        if pr.n_terminal else None
    bounded = np.flatnonzero(np.isfinite(pr.lbx) | np.isfinite(pr.ubx))
    n_inner = method.substeps - 1
    sub_bounded = bounded if method.bound_substeps and n_inner and bounded.size else \
        np.zeros(0, dtype=int)
    n_sub = pr.n_substep if n_inner else 0
    hs = _sx_function("hs", pr.callback("substep_constraints"), nx, nth) if n_sub else None

    def assemble(xa, X, U, R, p, Tk, th, xf, xs):
        """g in stage order, from the layout and the steps' outputs."""
        gap = xa[:, 1:] - (ca.vertcat(xf, Tk[:, :N]) if ft else xf)
        blocks = [gap]  # stage-local rows; columns are stages k = 0..N-1
        if pr.n_path:
            blocks.append(h.map(N)(X[:, :N], U, R[:, :N], th))
        if sub_bounded.size:
            # xs is nx x (N * n_inner); regroup so stage k's inner states form column k.
            blocks.append(ca.reshape(xs[sub_bounded.tolist(), :], sub_bounded.size * n_inner,
                                     N))
        if n_sub:
            # The same regrouping: stage k's n_inner evaluations of h_s form column k.
            blocks.append(ca.reshape(hs.map(N * n_inner)(xs, th), n_sub * n_inner, N))
        G = ca.vertcat(*blocks)
        init = X[:, 0] - p[:nx]
        g_parts = [G[:nxa, 0], init, G[nxa:, 0], ca.vec(G[:, 1:])]
        if pr.n_terminal:
            g_parts.append(hN(X[:, N], R[:, N], th))
        return ca.vertcat(*g_parts)

    g = assemble(xa, X, U, R, p, Tk, th, xf, xs)
    jac_g = None
    if method.compiled:
        lin = mapped_linearisation(m.f, nx, nu, method.substeps, N) if method.vectorised \
            else None
        jac_g = _assembled_jacobian(step, w, p, assemble, lay, nu, method.substeps,
                                    nonlinear_xs=bool(n_sub), linearisation=lin)

    f_other, residual = _cost(pr, X, U, R, th, dt, T_total)
    f = 0.5 * ca.sumsqr(residual) + f_other

    # The layout, and the bounds on w and g.
    offs = np.arange(N + 1) * ns
    x_index = offs[:, None] + np.arange(nx)
    u_index = offs[:N, None] + nxa + np.arange(nu)
    t_index = offs + nx if ft else None
    lbw, ubw, lbg_a, ubg_a = _nlp_bounds(pr, method, x_index, u_index, t_index, pr.lbx,
                                         pr.ubx, pr.lbu, pr.ubu, pr.path_bounds(),
                                         sub_bounded)
    n_stage = pr.n_path + sub_bounded.size * n_inner + n_sub * n_inner
    stage_ng = (nx + n_stage,) + (n_stage,) * (N - 1) + (pr.n_terminal,)

    return Transcription(
        problem=pr, method=method, nlp={"x": w, "p": p, "f": f, "g": g}, step=step,
        f_other=f_other, residual_expr=residual,
        lbw=lbw, ubw=ubw, lbg=lbg_a, ubg=ubg_a,
        equality=_frozen(lbg_a == ubg_a, bool),
        x_index=_frozen(x_index, int), u_index=_frozen(u_index, int),
        t_index=None if t_index is None else _frozen(t_index, int),
        stage_nx=(nxa,) * (N + 1), stage_nu=(nu,) * N + (0,), stage_ng=stage_ng,
        residual_size=int(residual.numel()), explicit_jac_g=jac_g,
        bounded_substeps=_frozen(sub_bounded, int),
    )


def _sx_function(name: str, callback, *sizes: int) -> ca.Function:
    """A problem callback of vectors of ``sizes`` as an SX Function (mapped over stages)."""
    syms = [ca.SX.sym(f"a{i}", n) for i, n in enumerate(sizes)]
    return ca.Function(name, syms, [ca.SX(callback(*syms))])


def _cost(pr: Problem, X, U, R, th, dt, T_total) -> tuple[ca.MX, ca.MX]:
    """``f_other`` and the residual of ``f = 1/2 |res|^2 + f_other``: the stage terms
    integrated over the intervals (``dt`` one value, or one per stage with free time)."""
    m, N, ft = pr.model, pr.intervals, pr.free_time
    nx, nu, nr, nth = m.nx, m.nu, pr.n_ref, pr.n_param
    stages = (X[:, :N], U, R[:, :N], th)
    f_other = ca.MX(0)
    if pr.stage_cost is not None:
        stage = _sx_function("l", pr.callback("stage_cost"), nx, nu, nr, nth).map(N)(*stages)
        f_other += ca.sum2(dt * stage) if ft else dt * ca.sum2(stage)
    if pr.terminal_cost is not None:
        f_other += _sx_function("V", pr.callback("terminal_cost"), nx, nr, nth)(
            X[:, N], R[:, N], th)
    if pr.time_cost:
        f_other += pr.time_cost * T_total
    res = []
    if pr.stage_residual is not None:
        stage_res = _sx_function("res", pr.callback("stage_residual"), nx, nu, nr,
                                 nth).map(N)(*stages)
        res.append(ca.vec(stage_res * ca.repmat(ca.sqrt(dt), stage_res.size1(), 1 if ft else N)))
    if pr.terminal_residual is not None:
        res.append(_sx_function("resN", pr.callback("terminal_residual"), nx, nr, nth)(
            X[:, N], R[:, N], th))
    return f_other, ca.vertcat(*res) if res else ca.MX(0, 1)


def _nlp_bounds(pr: Problem, method: MultipleShooting, x_index, u_index, t_index, lbx, ubx,
                lbu, ubu, path, sub_bounded):
    """``lbw, ubw, lbg, ubg`` (read-only) in the layout of :func:`transcribe`."""
    N, nx = pr.intervals, pr.model.nx
    nxa = nx + int(pr.free_time)
    n_inner = method.substeps - 1
    nw = int(x_index[-1, -1]) + 1 + int(pr.free_time)
    lbw, ubw = np.empty(nw), np.empty(nw)
    lbw[x_index], ubw[x_index] = lbx, ubx
    # x_0 is fixed by the x_0 - x0 = 0 row; not bounding it keeps a measured x0 that is
    # marginally outside the bounds feasible.
    lbw[x_index[0]], ubw[x_index[0]] = -np.inf, np.inf
    lbw[u_index], ubw[u_index] = lbu, ubu
    if t_index is not None:
        lbw[t_index], ubw[t_index] = pr.time_bounds
    # Rows per stage (N, n) so that node-wise path bounds fit in.
    lo_rows, hi_rows = [np.zeros((N, nxa))], [np.zeros((N, nxa))]
    if pr.n_path:
        lo_rows.append(np.asarray(path[0]))
        hi_rows.append(np.asarray(path[1]))
    if len(sub_bounded):
        lo_rows.append(np.tile(np.asarray(lbx)[sub_bounded], (N, n_inner)))
        hi_rows.append(np.tile(np.asarray(ubx)[sub_bounded], (N, n_inner)))
    if pr.n_substep and n_inner:
        lo_rows.append(np.tile(pr.lbg_substep, (N, n_inner)))
        hi_rows.append(np.tile(pr.ubg_substep, (N, n_inner)))
    lo, hi = np.hstack(lo_rows), np.hstack(hi_rows)
    lbg = [lo[0, :nxa], np.zeros(nx), lo[0, nxa:], lo[1:].ravel()]
    ubg = [hi[0, :nxa], np.zeros(nx), hi[0, nxa:], hi[1:].ravel()]
    if pr.n_terminal:
        lbg.append(pr.lbg_terminal)
        ubg.append(pr.ubg_terminal)
    return _frozen(lbw), _frozen(ubw), _frozen(np.concatenate(lbg)), _frozen(np.concatenate(ubg))


@dataclass(frozen=True)
class _Layout:
    """Sizes of the stage-wise layout of w and p."""

    nx: int
    nxa: int
    ns: int
    nr: int
    N: int
    ft: bool
    horizon: float

    def split(self, w, p):
        """``xa, X, U, R, Tk, dt, theta`` of symbols of any kind (MX or SX)."""
        nx, nxa, ns, nr, N = self.nx, self.nxa, self.ns, self.nr, self.N
        stages = ca.reshape(w[: N * ns], ns, N)
        xa = ca.horzcat(stages[:nxa, :], w[N * ns:])
        X, U = xa[:nx, :], stages[nxa:, :]
        n_ref = nx + (N + 1) * nr
        R = ca.reshape(p[nx:n_ref], nr, N + 1)
        theta = p[n_ref:]
        Tk = xa[nx, :] if self.ft else None
        dt = Tk[:, :N] / N if self.ft else ca.DM.ones(1, N) * (self.horizon / N)
        return xa, X, U, R, Tk, dt, theta


def _assembled_jacobian(step, w, p, assemble, lay: _Layout, nu: int, substeps: int,
                        nonlinear_xs: bool = False,
                        linearisation: ca.Function | None = None) -> ca.Function:
    """``nlp_jac_g(x, p) -> (g, jac_g_x)`` with the stage Jacobians placed by one SX copy.

    CasADi's AD of the MX graph evaluates the compiled stage Jacobians fast but spends as
    long again assembling the sparse NLP Jacobian from them. Here the constraints are built
    once more in SX with each step replaced by a linear model whose coefficients are symbols;
    the SX Jacobian of that is the NLP Jacobian as a function of those coefficients (a copy
    of each, plus the cheap path-constraint derivatives), and the compiled Jacobian feeds
    them in one mapped call. The model parameters are NLP parameters: their Jacobian blocks
    (empty in the compiled step) are never needed.

    With ``nonlinear_xs`` (constraints nonlinear in the inner sub-step states) the linear
    model is taken about the actual point, ``xs = xs_value + J (w - w_value)``, so that their
    derivatives are evaluated at the actual sub-step states: ``place`` then also takes the
    point ``w`` and the states ``xs`` (which change nothing in the rows linear in xs).

    ``linearisation``, from :func:`~ocp.integrators.mapped_linearisation`, gives the steps and their
    Jacobians on all stages in one vectorised call; without it the compiled step and its
    Jacobian are mapped over the stages.
    """
    nx, N = lay.nx, lay.N
    jac = step.jacobian()
    # Outputs of jac_F: d(xf, xs) / d(x0, u, p, theta); theta's blocks are left out.
    used = list(JACOBIAN_BLOCKS)
    ws, ps = ca.SX.sym("w", w.numel()), ca.SX.sym("p", p.numel())
    xa, X, U, R, Tk, dt, th = lay.split(ws, ps)
    n_inner = substeps - 1
    coeffs, nz = [], []
    for j in used:
        sp = jac.sparsity_out(j)
        syms = [ca.SX.sym(f"c{j}_{k}", sp) for k in range(N)]
        coeffs.append(syms)
        nz += [s_.nz[:] for s_ in syms]  # j-major, k-minor
    extra_in = []
    if nonlinear_xs and n_inner:
        w0s, xs0 = ca.SX.sym("w0", w.numel()), ca.SX.sym("xs0", nx, N * n_inner)
        _, X0, U0, _, _, dt0, _ = lay.split(w0s, ps)
        extra_in = [w0s, xs0]
    xf_cols, xs_cols = [], []
    for k in range(N):
        dx, du, dtk = X[:, k], U[:, k], dt[:, k]
        xf_cols.append(ca.mtimes(coeffs[0][k], dx) + ca.mtimes(coeffs[1][k], du)
                       + coeffs[2][k] * dtk)
        if n_inner:
            if extra_in:
                dx, du, dtk = dx - X0[:, k], du - U0[:, k], dtk - dt0[:, k]
            lin = ca.mtimes(coeffs[3][k], dx) + ca.mtimes(coeffs[4][k], du) + coeffs[5][k] * dtk
            lin = ca.reshape(lin, nx, n_inner)
            if extra_in:
                lin = lin + xs0[:, k * n_inner:(k + 1) * n_inner]
            xs_cols.append(lin)
    xf_s = ca.horzcat(*xf_cols)
    xs_s = ca.horzcat(*xs_cols) if xs_cols else ca.SX(nx, 0)
    g_s = assemble(xa, X, U, R, ps, Tk, th, xf_s, xs_s)
    c = ca.vertcat(*nz)
    ins = [ws, ps, c, *extra_in]
    # The SX Jacobian is most of a planner's build (0.3-0.4 s for the robot's 40 stages):
    # kept, serialised, under a key of the constraints it is the Jacobian of.
    place = stored_function("place_jac_g", ca.Function("g", ins, [g_s]).serialize(),
                            lambda: ca.Function("place_jac_g", ins, [ca.jacobian(g_s, ws)]))
    # The MX side: g itself, and the stage Jacobians from the compiled step, mapped.
    xam, Xm, Um, Rm, Tkm, dtm, thm = lay.split(w, p)
    mapped = linearisation
    if mapped is not None and all(
            mapped.sparsity_out(2 + i) == ca.repmat(jac.sparsity_out(j), 1, N)
            for i, j in enumerate(used)):
        xf, xs, *stage_blocks = mapped(Xm[:, :N], Um, dtm, thm)
        cm = ca.vertcat(*[b.nz[:] for b in stage_blocks])
    else:
        blocks = jac.map(N)(Xm[:, :N], Um, dtm, thm, 0, 0)
        cm = ca.vertcat(*[blocks[j].nz[:] for j in used])
        xf, xs = step.map(N)(Xm[:, :N], Um, dtm, thm)
    g = assemble(xam, Xm, Um, Rm, p, Tkm, thm, xf, xs)
    extra = [w, xs] if extra_in else []
    return ca.Function("nlp_jac_g", [w, p], [g, place(w, p, cm, *extra)], ["x", "p"],
                       ["g", "jac_g_x"])
