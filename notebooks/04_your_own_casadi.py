# %% [markdown]
# # 04 The dynamics in your own CasADi code
#
# `robot.f` and `robot.F` are plain `casadi.Function`s with named inputs and outputs, so they
# can be called on symbols inside any CasADi problem, saved and loaded, and turned into C.

# %%
import os
import tempfile

import casadi as ca
import numpy as np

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
opti = ca.Opti()
X = opti.variable(robot.nx, N + 1)
U = opti.variable(4, N)
x0 = robot.state_from_rotation(np.eye(3), d=[0.45] * 4)
opti.subject_to(X[:, 0] == x0)
for k in range(N):
    opti.subject_to(X[:, k + 1] == robot.F(x0=X[:, k], tau=U[:, k], dt=T / N)["xf"])
opti.subject_to(opti.bounded(0.01, X[robot.rail_indices, :], 0.9))
opti.subject_to(opti.bounded(-5, U, 5))
ix, iy = robot.index("x"), robot.index("y")
opti.subject_to(X[ix, N] == 0.5)
opti.subject_to(X[iy, N] == 0)
opti.subject_to(X[10:17, N] == 0)
opti.minimize(ca.sumsqr(U) * T / N)
guess = np.tile(x0, (N + 1, 1)).T
guess[ix] = np.linspace(0, 0.5, N + 1)
opti.set_initial(X, guess)
opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes"})
sol = opti.solve()
print("end:", sol.value(X[[ix, iy], N]).round(6), "cost:", round(sol.value(opti.f), 4))
assert abs(sol.value(X[ix, N]) - 0.5) < 1e-6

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
print(np.abs(np.array(F2(x, [1, 0, -1, 0.5], 0.05, robot.p_default)) - np.array(robot.F(x, [1, 0, -1, 0.5], 0.05))).max())
assert np.allclose(np.array(F2(x, [1, 0, -1, 0.5], 0.05, robot.p_default)), np.array(robot.F(x, [1, 0, -1, 0.5], 0.05)), atol=0)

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
