# %% [markdown]
# # 04 The dynamics in your own CasADi code
#
# `robot.f` and `robot.F` are plain `casadi.Function`s with named inputs and outputs, so they
# can be called on symbols inside any CasADi problem, saved and loaded, and turned into C.

# %%
import os
import tempfile
import time

import casadi as ca
import numpy as np

from ocp.integrators import compiled_step
from sphererobot import RobotParams, SphereRobot

robot = SphereRobot(RobotParams.paper(), "quaternion")
print(robot.f)
print(robot.F)

# %% [markdown]
# ## An `Opti` problem of your own
# Roll 0.5 m along +x in 3 s, rest to rest, with the cheapest torques, by multiple shooting over
# `robot.F`.

# %%
N, T = 30, 3.0
x0 = robot.state_from_rotation(np.eye(3), d=[0.45] * 4)
ix, iy = robot.index("x"), robot.index("y")


def roll_problem(step):
    """The roll as an `Opti` problem, with `step(x, u) -> x_next` for the dynamics."""
    opti = ca.Opti()
    X = opti.variable(robot.nx, N + 1)
    U = opti.variable(4, N)
    opti.subject_to(X[:, 0] == x0)
    for k in range(N):
        opti.subject_to(X[:, k + 1] == step(X[:, k], U[:, k]))
    opti.subject_to(opti.bounded(0.01, X[robot.rail_indices, :], 0.9))
    opti.subject_to(opti.bounded(-5, U, 5))
    opti.subject_to(X[ix, N] == 0.5)
    opti.subject_to(X[iy, N] == 0)
    opti.subject_to(X[10:17, N] == 0)
    opti.minimize(ca.sumsqr(U) * T / N)
    guess = np.tile(x0, (N + 1, 1)).T
    guess[ix] = np.linspace(0, 0.5, N + 1)
    opti.set_initial(X, guess)
    return opti, X, U


opti, X, U = roll_problem(lambda x, u: robot.F(x0=x, tau=u, dt=T / N)["xf"])
opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes"})
start = time.perf_counter()
sol = opti.solve()
slow_s, slow_iter = time.perf_counter() - start, sol.stats()["iter_count"]
u_slow = sol.value(U)
print(f"robot.F, exact Hessian: {slow_s:.2f} s, {slow_iter} iterations, "
      f"cost {sol.value(opti.f):.6f}, end {sol.value(X[[ix, iy], N]).round(6)}")
assert abs(sol.value(X[ix, N]) - 0.5) < 1e-6

# %% [markdown]
# ## The fast pieces: a compiled step and a Gauss-Newton Hessian
# That solve evaluates `robot.F`'s derivatives by interpreting CasADi graphs, and its exact
# Hessian through the RK4 stages, at every iteration. The toolkit's planner solves problems
# like this in a fraction of a second with two pieces that you can use too:
#
# - `ocp.integrators.compiled_step(robot, substeps)`: the RK4 step `F(x0, u, p, theta) -> (xf,
#   xs)` (`p` the step length, `theta` the parameters) compiled to C together with its
#   Jacobian, propagated by the chain rule through the RK4 stages (half the work of
#   differentiating the whole step). It is a `casadi.external` built on the model's compiled
#   RK4 kernel (`ocp.rk4`: the sub-step count and the step length are run-time arguments),
#   kept in the compile cache (`~/.cache/sphererobot`), so only the first call on a machine
#   compiles (about 3 s; another sub-step count links in a fraction of a second). The same
#   as one SX expression, to compile yourself: `ocp.integrators.rk4_step_jacobian(...)`.
# - a Gauss-Newton Hessian: the compiled step has first derivatives only, and the cost here is a
#   sum of squares, so the Hessian of the cost alone (IPOPT's `hess_lag`, without the
#   constraints' curvature) is cheap and good. (`hessian_approximation="limited-memory"` is the
#   other choice without second derivatives.)

# %%
F_fast = compiled_step(robot, substeps=robot.substeps)
print(F_fast)
opti, X, U = roll_problem(lambda x, u: F_fast(x, u, T / N, robot.p_default)[0])
lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", opti.ng)
cost_hessian = ca.triu(ca.hessian(opti.f, opti.x)[0])  # the cost's only: Gauss-Newton
hess_lag = ca.Function("nlp_hess_l", [opti.x, opti.p, lam_f, lam_g], [lam_f * cost_hessian])
opti.solver("ipopt", {"print_time": False, "hess_lag": hess_lag}, {"print_level": 0, "sb": "yes"})
start = time.perf_counter()
sol = opti.solve()
fast_s, fast_iter = time.perf_counter() - start, sol.stats()["iter_count"]
print(f"compiled step, Gauss-Newton: {fast_s:.2f} s, {fast_iter} iterations, "
      f"cost {sol.value(opti.f):.6f}; {slow_s / fast_s:.0f} times faster")
assert np.allclose(sol.value(U), u_slow, atol=1e-5)  # the same answer
assert fast_s < slow_s

# %% [markdown]
# ## The parameters are an input
# Every Function's last input is the parameter vector `p` (`robot.param_names`); left out, it is
# the robot's own (`robot.p_default`). So one Function, and one compiled library, serves every
# design: here a robot with heavier masses through the same `F`.

# %%
print(robot.param_names)
heavier = SphereRobot(RobotParams.paper().replace(moving_mass=0.4), "quaternion")
x = robot.state_from_rotation(np.eye(3), d=[0.3, 0.5, 0.6, 0.4], omega_body=[0.1, -0.2, 0.05])
via_p = np.array(robot.F(x, [1, 0, -1, 0.5], 0.05, heavier.p_default))
assert np.allclose(via_p, np.array(heavier.F(x, [1, 0, -1, 0.5], 0.05)), rtol=0, atol=1e-14)
assert not np.allclose(via_p, np.array(robot.F(x, [1, 0, -1, 0.5], 0.05)))

# %% [markdown]
# ## Save and load the Functions
# A saved Function is a plain `casadi.Function`: pass `p` explicitly.

# %%
folder = tempfile.mkdtemp()
path = os.path.join(folder, "F.casadi")
robot.F.save(path)
F2 = ca.Function.load(path)
loaded = np.array(F2(x, [1, 0, -1, 0.5], 0.05, robot.p_default))
original = np.array(robot.F(x, [1, 0, -1, 0.5], 0.05))
print("largest difference:", np.abs(loaded - original).max())
assert np.array_equal(loaded, original)

# %% [markdown]
# ## C code
# `sphererobot export --out DIR` writes `f`, `F` and their Jacobians as C with a header; here the
# CasADi code generator is called directly.

# %%
gen = ca.CodeGenerator("sphererobot_f.c", {"with_header": True})
gen.add(robot.f)
gen.add(robot.f.jacobian())
gen.generate(folder + os.sep)
print(sorted(os.listdir(folder)))
assert os.path.exists(os.path.join(folder, "sphererobot_f.h"))
