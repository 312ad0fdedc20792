"""Expression size and evaluation cost of the dynamics, and the Figure 4 simulation time.

Run: ``python benchmarks/dynamics.py [--repeat 2000]``. Prints, for each orientation form, the SX
instruction
counts of ``f``, its Jacobian and the Hessian of a scalar of its output (and the same for the
RK4 step ``F``), the median time of one evaluation of each, and the time to simulate the
paper's Figure 4 case (10 s, cvodes at 1e-12). The parameters are inputs (symbols), as in the
compiled model. ``--repeat`` sets the evaluations per timing sample (the Hessians a quarter of
it); the instruction counts do not depend on it.
"""

from __future__ import annotations

import argparse
import time

import casadi as ca
import numpy as np

from sphererobot import RobotParams, SphereRobot
from sphererobot.scenarios import paper_fig4, run_scenario


def median_time(fn, *args, repeat: int = 2000) -> float:
    fn(*args)
    samples = []
    for _ in range(7):
        t0 = time.perf_counter()
        for _ in range(repeat):
            fn(*args)
        samples.append((time.perf_counter() - t0) / repeat)
    return float(np.median(samples))


def derivative_functions(fn: ca.Function, nx: int, nu: int):
    """Jacobian of ``fn`` wrt (x, u) and the Hessian of ``lam . fn(x, u, p)``.

    The parameters ``p`` stay symbols, as in the compiled model that serves every design.
    """
    x = ca.SX.sym("x", nx)
    u = ca.SX.sym("u", nu)
    p = ca.SX.sym("p", fn.numel_in(fn.n_in() - 1))
    args = [x, u] + ([ca.SX.sym("dt")] if fn.n_in() == 4 else []) + [p]
    out = fn(*args)
    lam = ca.SX.sym("lam", out.numel())
    z = ca.vertcat(x, u)
    jac = ca.Function("jac_f", [*args], [ca.jacobian(out, z)])
    hess = ca.Function("hess_f", [*args, lam], [ca.hessian(ca.dot(lam, out), z)[0]])
    return jac, hess


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=2000,
                        help="evaluations per timing sample (default 2000)")
    repeat = max(1, parser.parse_args().repeat)
    rng = np.random.default_rng(0)
    print(f"{'form':<11} {'function':<8} {'n_instr':>9} {'jac':>9} {'hess':>9} "
          f"{'t_eval':>9} {'t_jac':>9} {'t_hess':>9}")
    for orientation in ("euler", "quaternion"):
        robot = SphereRobot(RobotParams.paper(), orientation)
        x0 = robot.state_from_euler([0.3, 1.1, -0.4, 0, 0, 0.2, 0.4, 0.6, 0.8],
                                    rng.normal(size=7))
        u0 = rng.normal(size=4)
        for name, fn in (("f", robot.f), ("F (RK4x2)", robot.F)):
            jac, hess = derivative_functions(fn, robot.nx, robot.nu)
            args = [x0, u0] + ([0.1] if fn.n_in() == 4 else []) + [robot.p_default]
            lam = rng.normal(size=robot.nx)
            print(f"{orientation:<11} {name:<8} {fn.n_instructions():>9} "
                  f"{jac.n_instructions():>9} {hess.n_instructions():>9} "
                  f"{median_time(fn, *args, repeat=repeat) * 1e6:>7.1f}us "
                  f"{median_time(jac, *args, repeat=repeat) * 1e6:>7.1f}us "
                  f"{median_time(hess, *args, lam, repeat=max(1, repeat // 4)) * 1e6:>7.1f}us")
    from ocp.integrators import rk4_step_jacobian

    for orientation in ("euler", "quaternion"):
        robot = SphereRobot(RobotParams.paper(), orientation)
        chain = rk4_step_jacobian(robot.f, robot.nx, robot.nu, robot.substeps)
        print(f"chain-rule Jacobian of F, {orientation} (as one SX expression; the compiled "
              f"kernel runs the same chain rule as a loop): {chain.n_instructions()} instructions")
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        result, _ = run_scenario(paper_fig4())
        times.append(time.perf_counter() - t0)
    print(f"Figure 4 simulation (10 s, cvodes 1e-12, Euler form): median {np.median(times):.3f} s; "
          f"energy drift {result.energy_drift:.2e}, max |residual| "
          f"{result.max_rolling_residual:.1e}")


if __name__ == "__main__":
    import warnings

    warnings.simplefilter("ignore")
    main()
