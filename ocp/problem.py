"""Continuous optimal-control problem description, independent of any transcription.

The problem is

    min   int_0^T [ l(x, u, r) + 1/2 |res(x, u, r)|^2 ] dt
          + V(x(T), r_N) + 1/2 |res_N(x(T), r_N)|^2 + w_T T
    s.t.  x' = f(x, u[, theta]),  x(0) = x0,
          lbx <= x <= ubx,  lbu <= u <= ubu,  lbg <= h(x, u) <= ubg,
          lbg_N <= h_N(x(T), r_N) <= ubg_N,  tmin <= T <= tmax (free time only),
          lbg_s <= h_s(x) <= ubg_s at the integrator's inner sub-step states,

where ``r`` is a time-varying reference that, like ``x0``, is given at solve time, and
``theta`` the model's parameters (a model whose ``f`` takes a third input), also given at solve
time: one transcription (and one compiled step) serves every parameter set. Every callback
may take ``theta`` as a trailing argument: ``l(x, u, r, theta)``, ``h(x, u, r, theta)``, ...
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from numbers import Real
from typing import Any, Protocol

import casadi as ca
import numpy as np

__all__ = ["Model", "Problem"]

StageFn = Callable[[Any, Any, Any], Any]
TerminalFn = Callable[[Any, Any], Any]
PathFn = Callable[[Any, Any], Any]


class Model(Protocol):
    """What ``ocp`` needs of a model (duck typed).

    ``f`` is ``(x, u) -> xdot`` or ``(x, u, theta) -> xdot``; a parametric model also has
    ``p_default``, the parameters used when a solve gives none (optional).
    """

    nx: int
    nu: int
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    f: ca.Function  # (x, u[, theta]) -> xdot, continuous dynamics


def with_params(fn: Callable[..., Any] | None, n_args: int) -> Callable[..., Any] | None:
    """``fn`` as a function of ``n_args`` arguments plus ``theta``, whatever its own arity.

    A callback may leave out the trailing ``theta`` (and, for path constraints, ``r``).
    """
    if fn is None:
        return None
    try:
        params = inspect.signature(fn).parameters.values()
        if any(p.kind == p.VAR_POSITIONAL for p in params):
            return fn
        arity = len(list(params))
    except (TypeError, ValueError):
        arity = n_args
    if arity > n_args:
        return fn
    return lambda *args: fn(*args[:arity])


def _bounds(name_lb: str, lb: Any, name_ub: str, ub: Any, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Return read-only float arrays of bounds, defaulting to -inf/+inf, checked for shape."""
    out = []
    for name, value, default in ((name_lb, lb, -np.inf), (name_ub, ub, np.inf)):
        arr = np.full(n, default) if value is None else np.asarray(value, dtype=float).ravel()
        if arr.shape != (n,):
            raise ValueError(f"{name} has {arr.size} entries; {n} are required")
        if np.isnan(arr).any():
            raise ValueError(f"{name}={arr.tolist()} contains NaN; use +-inf for no bound")
        arr = arr.copy()
        arr.flags.writeable = False
        out.append(arr)
    lo, hi = out
    if (lo > hi).any():
        bad = np.flatnonzero(lo > hi).tolist()
        raise ValueError(f"{name_lb} > {name_ub} at indices {bad}; lower bounds must be <= upper")
    return lo, hi


def _probe(fn: Callable[..., Any], args: tuple[Any, ...], name: str) -> int:
    """Call a user function on SX symbols and return its output length, checking it is a vector."""
    try:
        out = ca.SX(fn(*args))
    except Exception as exc:  # user code: report which callable failed and why
        raise ValueError(f"{name} could not be evaluated on casadi SX symbols: {exc}") from exc
    if out.size2() != 1 and out.size1() != 1 and out.numel() > 0:
        raise ValueError(f"{name} must return a vector, got shape {out.shape}")
    return int(out.numel())


@dataclass(frozen=True, kw_only=True)
class Problem:
    """An optimal-control problem on a model, with x0 and references left as parameters.

    Parameters
    ----------
    model : Model
        Anything with ``nx, nu, state_names, control_names`` and ``f(x, u) -> xdot``.
    horizon : float
        Horizon T (s); the initial guess of T when ``free_time`` is set.
    intervals : int
        Number of shooting intervals N.
    lbx, ubx : array_like of length nx, optional
        State bounds (units of the states); +-inf for none.
    lbu, ubu : array_like of length nu, optional
        Control bounds.
    stage_cost : callable ``(x, u, r) -> scalar``, optional
        Lagrange term l, integrated by the rectangle rule ``dt * l(x_k, u_k, r_k)``.
    stage_residual : callable ``(x, u, r) -> vector``, optional
        Least-squares Lagrange term: adds ``dt * 1/2 |res|^2``; enables Gauss-Newton.
    terminal_cost : callable ``(x, r) -> scalar``, optional
        Mayer term V evaluated at x_N with r_N.
    terminal_residual : callable ``(x, r) -> vector``, optional
        Least-squares Mayer term ``1/2 |res_N|^2``.
    path_constraints : callable ``(x, u) -> vector`` or ``(x, u, r) -> vector``, optional
        h, imposed at nodes k = 0..N-1 with bounds ``lbg, ubg``; with three arguments it
        also sees the node's reference r_k.
    lbg, ubg : array_like, optional
        Bounds of ``path_constraints``, shape (n_path,) for every node or (N, n_path) node by
        node (+-inf frees a row at a node); default 0 (equality) when omitted.
    substep_constraints : callable ``(x) -> vector`` or ``(x, theta) -> vector``, optional
        h_s, imposed at the states of the inner integrator sub-steps (between the nodes),
        with bounds ``lbg_substep <= h_s <= ubg_substep``: a constraint on the state that
        must hold along the trajectory, not only at the nodes (impose it at the nodes too
        through ``path_constraints``). Without inner sub-steps (``substeps=1``) it adds
        nothing.
    lbg_substep, ubg_substep : array_like, optional
        Bounds of ``substep_constraints``, shape (n_substep,); default 0 and +inf
        (``h_s >= 0``).
    terminal_constraints : callable ``(x, r) -> vector``, optional
        h_N at x_N; equality where ``lbg_terminal == ubg_terminal``.
    lbg_terminal, ubg_terminal : array_like, optional
        Bounds of ``terminal_constraints``; default 0.
    n_ref : int
        Size of the per-node reference r (N + 1 of them are parameters).
    free_time : bool
        Optimise T as well.
    time_bounds : (float, float)
        (tmin, tmax) in s when ``free_time``.
    time_cost : float
        Weight w_T (1/s) on T; with no other cost this is minimum time.
    """

    model: Any
    horizon: float
    intervals: int
    lbx: Any = None
    ubx: Any = None
    lbu: Any = None
    ubu: Any = None
    stage_cost: StageFn | None = None
    stage_residual: StageFn | None = None
    terminal_cost: TerminalFn | None = None
    terminal_residual: TerminalFn | None = None
    path_constraints: PathFn | None = None
    lbg: Any = None
    ubg: Any = None
    substep_constraints: Callable[..., Any] | None = None
    lbg_substep: Any = None
    ubg_substep: Any = None
    terminal_constraints: TerminalFn | None = None
    lbg_terminal: Any = None
    ubg_terminal: Any = None
    n_ref: int = 0
    free_time: bool = False
    time_bounds: tuple[float, float] = (1e-3, np.inf)
    time_cost: float = 0.0
    n_path: int = field(init=False, repr=False)
    n_terminal: int = field(init=False, repr=False)
    n_substep: int = field(init=False, repr=False)
    n_param: int = field(init=False, repr=False)
    param_default: Any = field(init=False, repr=False)

    def __post_init__(self) -> None:
        m = self.model
        for attr in ("nx", "nu", "state_names", "control_names", "f"):
            if not hasattr(m, attr):
                raise ValueError(f"model {m!r} lacks {attr!r}; a model needs nx, nu, "
                                 "state_names, control_names and f(x, u) -> xdot")
        nx, nu = m.nx, m.nu
        if len(m.state_names) != nx or len(m.control_names) != nu:
            raise ValueError(f"model names do not match nx={nx}, nu={nu}")
        if not isinstance(m.f, ca.Function) or m.f.n_in() not in (2, 3):
            raise ValueError("model.f must be a casadi.Function (x, u) -> xdot or "
                             "(x, u, theta) -> xdot")
        if m.f.size_in(0) != (nx, 1) or m.f.size_in(1) != (nu, 1) or m.f.size_out(0) != (nx, 1):
            raise ValueError(f"model.f has inputs {m.f.size_in(0)}, {m.f.size_in(1)} and "
                             f"output {m.f.size_out(0)}; ({nx},1), ({nu},1) -> ({nx},1) required")
        n_param = 0
        default = None
        if m.f.n_in() == 3:
            n_param = int(m.f.numel_in(2))
            if m.f.size2_in(2) not in (0, 1):
                raise ValueError(f"model.f's parameter input has shape {m.f.size_in(2)}; a "
                                 "column vector is required")
            if getattr(m, "p_default", None) is not None:
                default = np.array(m.p_default, dtype=float).ravel()
                if default.shape != (n_param,) or not np.isfinite(default).all():
                    raise ValueError(f"model.p_default must be {n_param} finite values")
                default.flags.writeable = False
        object.__setattr__(self, "n_param", n_param)
        object.__setattr__(self, "param_default", default)
        if not (isinstance(self.horizon, Real) and np.isfinite(self.horizon)
                and self.horizon > 0):
            raise ValueError(f"horizon={self.horizon!r} is not allowed; use a finite T > 0 (s)")
        if isinstance(self.intervals, bool) or not isinstance(self.intervals, int | np.integer) \
                or self.intervals < 1:
            raise ValueError(f"intervals={self.intervals!r} is not allowed; use an int N >= 1")
        if isinstance(self.n_ref, bool) or not isinstance(self.n_ref, int) or self.n_ref < 0:
            raise ValueError(f"n_ref={self.n_ref!r} is not allowed; use an int >= 0")
        if not isinstance(self.free_time, bool):
            raise ValueError(f"free_time={self.free_time!r} is not allowed; use True or False")
        if not (np.isfinite(self.time_cost) and self.time_cost >= 0):
            raise ValueError(f"time_cost={self.time_cost!r} is not allowed; "
                             "use a finite value >= 0")
        tmin, tmax = (float(v) for v in self.time_bounds)
        if not (0 < tmin <= tmax):
            raise ValueError(f"time_bounds={self.time_bounds!r} is not allowed; "
                             "need 0 < tmin <= tmax")
        if self.free_time and not (tmin <= self.horizon <= tmax):
            raise ValueError(f"horizon={self.horizon} (the initial guess of T) is outside "
                             f"time_bounds={self.time_bounds}")
        if not self.free_time and self.time_cost != 0:
            raise ValueError("time_cost is only allowed with free_time=True")
        object.__setattr__(self, "intervals", int(self.intervals))
        object.__setattr__(self, "horizon", float(self.horizon))
        object.__setattr__(self, "time_bounds", (tmin, tmax))
        object.__setattr__(self, "time_cost", float(self.time_cost))
        for lo, hi, n in (("lbx", "ubx", nx), ("lbu", "ubu", nu)):
            a, b = _bounds(lo, getattr(self, lo), hi, getattr(self, hi), n)
            object.__setattr__(self, lo, a)
            object.__setattr__(self, hi, b)

        x, u, r = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("r", self.n_ref)
        th = ca.SX.sym("theta", n_param)
        for name in ("stage_cost", "terminal_cost"):
            fn = self.callback(name)
            args = (x, u, r, th) if name == "stage_cost" else (x, r, th)
            if fn is not None and _probe(fn, args, name) != 1:
                raise ValueError(f"{name} must return a scalar")
        if self.stage_residual is not None:
            _probe(self.callback("stage_residual"), (x, u, r, th), "stage_residual")
        if self.terminal_residual is not None:
            _probe(self.callback("terminal_residual"), (x, r, th), "terminal_residual")
        n_path = 0 if self.path_constraints is None else _probe(
            self.path_constraint_function(), (x, u, r, th), "path_constraints")
        n_term = 0 if self.terminal_constraints is None else _probe(
            self.callback("terminal_constraints"), (x, r, th), "terminal_constraints")
        for name in ("lbg", "ubg"):
            v = getattr(self, name)
            if self.path_constraints is not None and v is not None and np.ndim(v) == 2:
                arr = np.asarray(v, dtype=float)
                if arr.shape != (self.intervals, n_path) or np.isnan(arr).any():
                    raise ValueError(f"{name} of shape {arr.shape} is not allowed; node-wise "
                                     f"bounds need shape ({self.intervals}, {n_path}), no NaN")
        for lo, hi, n, given in (("lbg", "ubg", n_path, self.path_constraints),
                                 ("lbg_terminal", "ubg_terminal", n_term,
                                  self.terminal_constraints)):
            vlo, vhi = getattr(self, lo), getattr(self, hi)
            if given is None and (vlo is not None or vhi is not None):
                raise ValueError(f"{lo}/{hi} given without the constraint function they bound")
            vlo = np.zeros(n) if vlo is None else vlo
            vhi = np.zeros(n) if vhi is None else vhi
            if lo == "lbg" and (np.ndim(vlo) == 2 or np.ndim(vhi) == 2):
                # Node-wise bounds: check them row by row, keep them (N, n_path).
                rows = [_bounds(lo, a, hi, b, n) for a, b in zip(
                    np.broadcast_to(vlo, (self.intervals, n)),
                    np.broadcast_to(vhi, (self.intervals, n)))]
                a, b = (np.array([r[j] for r in rows]) for j in (0, 1))
                a.flags.writeable = b.flags.writeable = False
            else:
                a, b = _bounds(lo, vlo, hi, vhi, n)
            object.__setattr__(self, lo, a)
            object.__setattr__(self, hi, b)
        object.__setattr__(self, "n_path", n_path)
        object.__setattr__(self, "n_terminal", n_term)
        n_sub = 0 if self.substep_constraints is None else _probe(
            self.callback("substep_constraints"), (x, th), "substep_constraints")
        if self.substep_constraints is None and (self.lbg_substep is not None
                                                 or self.ubg_substep is not None):
            raise ValueError("lbg_substep/ubg_substep given without substep_constraints")
        a, b = _bounds("lbg_substep", np.zeros(n_sub) if self.lbg_substep is None
                       else self.lbg_substep, "ubg_substep",
                       np.full(n_sub, np.inf) if self.ubg_substep is None
                       else self.ubg_substep, n_sub)
        object.__setattr__(self, "lbg_substep", a)
        object.__setattr__(self, "ubg_substep", b)
        object.__setattr__(self, "n_substep", n_sub)

    def callback(self, name: str) -> Callable[..., Any] | None:
        """The callback ``name`` taking its full arguments plus ``theta`` (or ``None``)."""
        n_args = {"stage_cost": 3, "stage_residual": 3, "terminal_cost": 2,
                  "terminal_residual": 2, "terminal_constraints": 2, "path_constraints": 3,
                  "substep_constraints": 1}
        return with_params(getattr(self, name), n_args[name])

    def path_constraint_function(self) -> Callable[[Any, Any, Any, Any], Any]:
        """``path_constraints`` as a function of ``(x, u, r, theta)`` whatever its arity."""
        if self.path_constraints is None:
            raise ValueError("the problem has no path constraints")
        return self.callback("path_constraints")

    def path_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the path constraints node by node, each (N, n_path)."""
        return (np.broadcast_to(self.lbg, (self.intervals, self.n_path)),
                np.broadcast_to(self.ubg, (self.intervals, self.n_path)))

    @property
    def least_squares(self) -> bool:
        """True if a residual is given, so a Gauss-Newton Hessian can be formed."""
        return self.stage_residual is not None or self.terminal_residual is not None
