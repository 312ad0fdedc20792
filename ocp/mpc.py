"""Model-predictive control on top of a multiple-shooting transcription.

Two schemes (:class:`MpcOptions`):

- ``"rti"``, the real-time iteration (acados style): one Gauss-Newton SQP step per control
  period. The linearisation, the QP (HPIPM with the stage structure) and the update are one
  CasADi Function built once; each step only shifts the previous solution, calls it, and
  reads the first control.
- ``"full"``: the NLP solved to tolerance with an iteration cap, warm-started primal and dual
  from the shifted previous solution.

A step whose solve fails never stops the loop: the controller applies the shifted previous
plan (the control it had planned for this instant) and says so in the step's result.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Literal

import casadi as ca
import numpy as np

from .result import OcpResult
from .solvers import SolverOptions, build_solver
from .transcription import Transcription

__all__ = ["MpcController", "MpcOptions", "MpcStep"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class MpcOptions:
    """Options of the controller.

    Parameters
    ----------
    scheme : {"rti", "full"}
        One SQP step per period, or a full solve.
    solver : SolverOptions, optional
        For ``"full"``: the NLP solver (default IPOPT, Gauss-Newton when the problem is a
        least-squares one, at most 100 iterations, tolerance 1e-6).
    qp_iter_max : int
        For ``"rti"``: HPIPM's iteration cap.
    qp_tol : float
        For ``"rti"``: HPIPM's residual tolerances.
    qp_mode : {"speed", "speed_abs", "balance", "robust"}
        For ``"rti"``: HPIPM's mode. ``"speed_abs"`` stops on absolute residuals and skips
        some of the work of ``"speed"``.
    """

    scheme: Literal["rti", "full"] = "rti"
    solver: SolverOptions | None = None
    qp_iter_max: int = 50
    qp_tol: float = 1e-6
    qp_mode: Literal["speed", "speed_abs", "balance", "robust"] = "speed"

    def __post_init__(self) -> None:
        if self.qp_mode not in ("speed", "speed_abs", "balance", "robust"):
            raise ValueError(f"qp_mode={self.qp_mode!r} is not allowed; choose speed, "
                             "speed_abs, balance or robust")
        if self.scheme not in ("rti", "full"):
            raise ValueError(f"scheme={self.scheme!r} is not allowed; choose 'rti' or 'full'")
        if isinstance(self.qp_iter_max, bool) or not isinstance(self.qp_iter_max, int) \
                or self.qp_iter_max < 1:
            raise ValueError(f"qp_iter_max={self.qp_iter_max!r} must be an integer >= 1")
        if not (np.isfinite(self.qp_tol) and 0 < self.qp_tol < 1):
            raise ValueError(f"qp_tol={self.qp_tol!r} must be in (0, 1)")


@dataclass(frozen=True)
class MpcStep:
    """What one controller step did."""

    u: np.ndarray
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    fallback: bool


@dataclass(eq=False)
class _Memory:
    w: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    started: bool = False


def _shift_index(tr: Transcription) -> tuple[np.ndarray, np.ndarray]:
    """Index maps that move every stage's variables and multipliers one stage earlier."""
    N = tr.problem.intervals
    w_idx = np.arange(tr.nw)
    nxa = tr.stage_nx[0]
    ns = nxa + tr.stage_nu[0]
    for k in range(N - 1):
        w_idx[k * ns:(k + 1) * ns] = np.arange((k + 1) * ns, (k + 2) * ns)
    # last interval: keep its control, take the final state for x_{N-1}; x_N stays.
    w_idx[(N - 1) * ns:(N - 1) * ns + nxa] = np.arange(N * ns, N * ns + nxa)
    # Constraint rows: stage 0 is [gap_0, init, rest_0]; stage k >= 1 is [gap_k, rest_k].
    nx = tr.problem.model.nx
    rows, start = [], 0
    for k in range(N):
        size = tr.stage_ng[k] + nxa
        rows.append(np.arange(start, start + size))
        start += size
    g_idx = np.arange(tr.ng)
    for k in range(N - 1):
        src, dst = rows[k + 1], rows[k]
        if k == 0:  # keep the init rows of stage 0 in place
            dst = np.concatenate([dst[:nxa], dst[nxa + nx:]])
        g_idx[dst] = src
    return w_idx, g_idx


class MpcController:
    """A receding-horizon controller built once from a transcription.

    The transcription's parameters are the measured state and the references at the nodes
    (``ocp.Transcription.parameters``). The problem must be least-squares (a
    ``stage_residual``) for the real-time iteration.

    Parameters
    ----------
    transcription : Transcription
    options : MpcOptions
    """

    def __init__(self, transcription: Transcription, options: MpcOptions | None = None):
        self.transcription = tr = transcription
        self.options = o = options or MpcOptions()
        if tr.problem.free_time:
            raise ValueError("MPC needs a fixed horizon; the problem has free_time=True")
        self._w_shift, self._g_shift = _shift_index(tr)
        self._memory: _Memory | None = None
        if o.scheme == "rti":
            if not tr.problem.least_squares:
                raise ValueError("scheme='rti' needs a least-squares problem (stage_residual)")
            self._rti = self._build_rti()
        else:
            # A cap of 20 was too low for the robot's cold start (29 iterations), and every
            # step then failed from the same start; warm re-solves take about 4.
            so = o.solver or SolverOptions(
                solver="ipopt", max_iter=100, tol=1e-6,
                hessian="gauss-newton" if tr.problem.least_squares else "exact")
            self._solver = build_solver(tr, so)

    # -- build --------------------------------------------------------------------------------
    def _build_rti(self) -> ca.Function:
        tr, o = self.transcription, self.options
        N = tr.problem.intervals
        w = ca.MX.sym("w", tr.nw)
        p = ca.MX.sym("p", tr.np)
        g, jac_g = tr.jac_g_function(w, p)
        # The Gauss-Newton cost model involves no step, so it expands to SX: evaluated by
        # the SX machine it costs a fraction of the MX graph it comes from.
        wc, pc = tr.nlp["x"], tr.nlp["p"]
        res, jac_res = tr.residual_function(wc, pc)
        cost = ca.Function("rti_cost", [wc, pc], [
            ca.mtimes(jac_res.T, jac_res) + ca.hessian(tr.f_other, wc)[0],
            ca.mtimes(jac_res.T, res) + ca.gradient(tr.f_other, wc)]).expand()
        hess, grad = cost(w, p)
        qp_opts = {
            "N": N, "nx": list(tr.stage_nx), "nu": list(tr.stage_nu), "ng": list(tr.stage_ng),
            "error_on_fail": False, "print_problem": False,
            "hpipm": {"mode": o.qp_mode, "iter_max": o.qp_iter_max,
                      **{f"res_{k}_max": o.qp_tol for k in "gbdm"}, "warm_start": 0},
        }
        self._qp = ca.conic("rti_qp", "hpipm", {"h": hess.sparsity(), "a": jac_g.sparsity()},
                            qp_opts)
        lbg, ubg = ca.MX.sym("lbg", tr.ng), ca.MX.sym("ubg", tr.ng)
        lbw, ubw = ca.MX.sym("lbw", tr.nw), ca.MX.sym("ubw", tr.nw)
        self._last_bounds = None  # (the mapping, its DM vectors)
        self._default_bounds = tuple(ca.DM(getattr(tr, k)) for k in ("lbw", "ubw", "lbg",
                                                                     "ubg"))
        # The linearisation is one Function call; the QP is called from Python so that its
        # status can be read (a QP called inside a Function keeps no statistics). The bounds
        # are inputs, so a solve can set other torque limits (another design) at no cost.
        return ca.Function("rti_linearise", [w, p, lbw, ubw, lbg, ubg],
                           [hess, grad, jac_g, lbg - g, ubg - g, lbw - w, ubw - w],
                           ["w", "p", "lbw", "ubw", "lbg", "ubg"],
                           ["h", "g", "a", "lba", "uba", "lbx", "ubx"])

    def _bounds(self, bounds) -> tuple:
        """The QP's bound vectors: the transcription's, or those of ``bounds``; converted once
        for a run that passes the same mapping at every step, not at each step."""
        if bounds is None:
            return self._default_bounds
        if self._last_bounds is None or self._last_bounds[0] is not bounds:
            dm = tuple(ca.DM(v) for v in self.transcription.bound_vectors(bounds))
            self._last_bounds = (bounds, dm)
        return self._last_bounds[1]

    # -- run ----------------------------------------------------------------------------------
    def reset(self, guess: OcpResult | np.ndarray | None = None) -> None:
        """Forget the previous solution; optionally start from ``guess``."""
        self._memory = None
        if guess is not None:
            tr = self.transcription
            w = guess.w if isinstance(guess, OcpResult) else np.asarray(guess, float).ravel()
            if w.size != tr.nw:
                raise ValueError(f"guess has {w.size} variables; the transcription has {tr.nw}")
            lam_x = guess.lam_x if isinstance(guess, OcpResult) else np.zeros(tr.nw)
            lam_g = guess.lam_g if isinstance(guess, OcpResult) else np.zeros(tr.ng)
            self._memory = _Memory(np.array(w), np.array(lam_x), np.array(lam_g), True)

    def warm_up(self, x0, refs=None, iterations: int = 30, *, params=None,
                bounds=None) -> int:
        """Converge at the start: iterate at ``(x0, refs)`` without shifting.

        The first :meth:`step` then starts from this solution (not shifted). Returns the
        iterations done (a real-time iteration stops early once its step is tiny).
        ``params`` and ``bounds`` as for :meth:`step`.
        """
        tr = self.transcription
        p = tr.parameters(np.asarray(x0, dtype=float), refs, params)
        x0 = p[: tr.problem.model.nx]
        if self._memory is None:
            self._memory = _Memory(tr.initial_guess(x0), np.zeros(tr.nw), np.zeros(tr.ng))
        mem = self._memory
        done = 0
        for _ in range(iterations if self.options.scheme == "rti" else 3):
            before = mem.w.copy()
            fallback_u = mem.w[tr.u_index[0]].copy()
            res = (self._rti_step if self.options.scheme == "rti" else self._full_step)(
                mem, p, fallback_u, bounds)
            done += 1
            if res.success and (self.options.scheme == "full"
                                or np.max(np.abs(mem.w - before)) < 1e-8):
                break
        mem.started = False
        return done

    def planned(self) -> tuple[np.ndarray, np.ndarray]:
        """The current plan: states (N+1, nx) and controls (N, nu)."""
        if self._memory is None:
            raise ValueError("the controller has not run yet")
        x, u, _ = self.transcription.unpack(self._memory.w)
        return x, u

    def step(self, x_measured, refs=None, *, params=None, bounds=None) -> MpcStep:
        """One control period: returns the control to apply now.

        Parameters
        ----------
        x_measured : array_like (nx)
            The measured (or estimated) state.
        refs : array_like (N+1, n_ref), optional
            The references at the nodes of the horizon starting now.
        params : array_like, optional
            The predictor's model parameters (default: the model's ``p_default``).
        bounds : mapping, optional
            ``lbw, ubw, lbg, ubg`` replacing the transcription's.
        """
        tr = self.transcription
        p = tr.parameters(np.asarray(x_measured, dtype=float), refs, params)
        x0 = p[: tr.problem.model.nx]
        mem = self._memory
        if mem is None:
            w = tr.initial_guess(x0)
            mem = self._memory = _Memory(w, np.zeros(tr.nw), np.zeros(tr.ng), False)
        elif mem.started:
            mem.w = mem.w[self._w_shift]
            mem.lam_x = mem.lam_x[self._w_shift]
            mem.lam_g = mem.lam_g[self._g_shift]
        mem.started = True
        # The shifted plan, kept as the fallback: its first control is the one planned for now.
        fallback_u = mem.w[tr.u_index[0]].copy()
        if self.options.scheme == "rti":
            return self._rti_step(mem, p, fallback_u, bounds)
        return self._full_step(mem, p, fallback_u, bounds)

    def _rti_step(self, mem: _Memory, p: np.ndarray, fallback_u: np.ndarray,
                  bounds=None) -> MpcStep:
        tr = self.transcription
        start = time.perf_counter()
        w0 = mem.w.copy()
        w0[tr.x_index[0]] = p[: tr.problem.model.nx]
        try:
            h, g, a, lba, uba, lbx, ubx = self._rti(w0, p, *self._bounds(bounds))
            sol = self._qp(h=h, g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx,
                           lam_x0=mem.lam_x, lam_a0=mem.lam_g)
            stats = self._qp.stats()
            ok = bool(stats.get("success", False))
            status = str(stats.get("return_status", "unknown"))
            iters = int(stats.get("iter_count", 1))
            w = w0 + sol["x"].full().ravel()
            lam_x, lam_g = sol["lam_x"], sol["lam_a"]
            ok = ok and bool(np.all(np.isfinite(w)))
        except RuntimeError as exc:
            ok, status, iters = False, f"exception: {str(exc).splitlines()[-1]}", 0
        elapsed = time.perf_counter() - start
        if ok:
            mem.w, mem.lam_x, mem.lam_g = w, lam_x.full().ravel(), lam_g.full().ravel()
            return MpcStep(u=w[tr.u_index[0]], success=True, status=status, iterations=iters,
                           solve_time_s=elapsed, fallback=False)
        log.warning("RTI step failed (%s); applying the shifted previous plan", status)
        return MpcStep(u=fallback_u, success=False, status=status, iterations=iters,
                       solve_time_s=elapsed, fallback=True)

    def _full_step(self, mem: _Memory, p: np.ndarray, fallback_u: np.ndarray,
                   bounds=None) -> MpcStep:
        tr = self.transcription
        nx = tr.problem.model.nx
        warm = None
        guess = mem.w
        if np.any(mem.lam_g):
            warm = _as_result(tr, mem.w, mem.lam_x, mem.lam_g)
            guess = None
        theta = p[tr.np - tr.problem.n_param:]
        result = self._solver.solve(p[:nx], refs=_refs_of(tr, p), initial_guess=guess,
                                    warm_start=warm, params=theta, bounds=bounds)
        if result.success:
            mem.w, mem.lam_x, mem.lam_g = result.w, result.lam_x, result.lam_g
            return MpcStep(u=result.u[0], success=True, status=result.status,
                           iterations=result.iterations, solve_time_s=result.solve_time_s,
                           fallback=False)
        log.warning("MPC solve failed (%s); applying the shifted previous plan", result.status)
        if np.all(np.isfinite(result.w)):
            # Keep the solver's last iterate as the next start (primal only): restarting
            # from the same shifted plan would fail the same way again.
            mem.w = result.w
            mem.lam_x, mem.lam_g = np.zeros(tr.nw), np.zeros(tr.ng)
        return MpcStep(u=fallback_u, success=False, status=result.status,
                       iterations=result.iterations, solve_time_s=result.solve_time_s,
                       fallback=True)


def _refs_of(tr: Transcription, p: np.ndarray) -> np.ndarray | None:
    pr = tr.problem
    if pr.n_ref == 0:
        return None
    n = pr.model.nx
    return p[n:n + (pr.intervals + 1) * pr.n_ref].reshape(pr.intervals + 1, pr.n_ref)


def _as_result(tr: Transcription, w, lam_x, lam_g) -> OcpResult:
    x, u, T = tr.unpack(w)
    m = tr.problem.model
    return OcpResult(t=np.linspace(0, T, tr.problem.intervals + 1), x=x, u=u,
                     state_names=tuple(m.state_names), control_names=tuple(m.control_names),
                     cost=np.nan, success=True, status="shifted", iterations=0,
                     solve_time_s=0.0, w=np.asarray(w), lam_x=np.asarray(lam_x),
                     lam_g=np.asarray(lam_g))

