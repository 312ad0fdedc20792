# %% [markdown]
# # 01 The robot and its dynamics
#
# A spherical shell of radius `R` and mass `M` carries four point masses `m`, each on a rail from
# the centre towards the shell. The rails point to the corners of a tetrahedron (angle
# `acos(-1/3)` between any two). Moving the masses moves the centre of mass off the centre;
# gravity then tips the shell and it rolls without slipping.
#
# The model is built once as CasADi Functions. Rolling is built into the state, so the rolling
# constraint of eqs. (24)-(25) holds to rounding.

# %%
import os

import numpy as np

from sphererobot import RobotParams, SphereRobot, simulate
from sphererobot.geometry import RAIL_DIRECTIONS

QUICK = os.environ.get("SPHEREROBOT_QUICK") == "1"  # short runs in the test suite
params = RobotParams.paper()
print(params)
print("rail directions (body frame, columns):\n", RAIL_DIRECTIONS.round(4))

# %% [markdown]
# ## Frames and state
# World: z up, floor at z = -R. Body: at the centre, `R_WB = Rz(phi) Rx(theta) Rz(psi)`.
# The Euler form's state is `[phi, theta, psi, x, y, d1..d4, phi_dot, theta_dot, psi_dot,
# d1_dot..d4_dot]`.

# %%
robot = SphereRobot(params, "euler")
print(robot.state_names)
print("f:", robot.f, "instructions:", robot.f.n_instructions())

# %% [markdown]
# ## The paper's Figure 4
# Eq. (33) as printed gives `xdot = ydot = 0` while the sphere turns: that breaks rolling, and
# the model says so and uses the consistent velocities. The masses are held by their motors.

# %%
import warnings

from sphererobot.scenarios import paper_fig4, run_scenario

scenario = paper_fig4()
if QUICK:
    from dataclasses import replace
    scenario = replace(scenario, duration=2.0)
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    fig4, notes = run_scenario(scenario)
print(notes)
print(f"energy drift {fig4.energy_drift:.2e}, max rolling residual {fig4.max_rolling_residual:.1e}")
assert fig4.energy_drift < 1e-8 and fig4.max_rolling_residual < 1e-10

# %%
import matplotlib.pyplot as plt

from sphererobot.plotting import plot_energy, plot_path, plot_residual

fig, axes = plt.subplots(1, 3, figsize=(15, 4))
plot_path(fig4, axes[0])
plot_energy(fig4, axes[1])
plot_residual(fig4, axes[2])
fig.tight_layout()

# %% [markdown]
# ## Energy with the motors working
# With torques acting, the energy changes by the motors' work: `dE/dt = sum tau_i d_i_dot / r`.

# %%
x = robot.state_from_euler([0.2, 1.2, -0.3, 0, 0, 0.3, 0.5, 0.6, 0.4], [0.3, -0.5, 0.2, 0.1, 0, -0.1, 0.05])
tau = np.array([0.5, -0.2, 0.3, 0.1])
import casadi as ca

xs = ca.SX.sym("x", robot.nx)
dE = ca.Function("dE", [xs], [ca.jtimes(robot.energy(xs), xs, robot.f(xs, tau))])
print("dE/dt =", float(dE(x)), " motor power =", float(robot.motor_power(x, tau)))
assert abs(float(dE(x)) - float(robot.motor_power(x, tau))) < 1e-9

# %% [markdown]
# ## The Euler angles' singularity, and the quaternion form
# At `sin(theta) = 0` (rail 1 vertical, the resting pose) the Euler form divides by zero. The
# quaternion form (unit quaternion and body angular velocity) has no such pose.

# %%
quat = SphereRobot(params, "quaternion")
for theta in (1e-2, 1e-5, 1e-8):
    xe = robot.state_from_euler([0, theta, 0, 0, 0, 0.6, 0.3, 0.3, 0.3], [0, 0.1, 0, 0, 0, 0, 0])
    print(f"theta={theta:g}: largest Euler acceleration {np.abs(np.array(robot.f(xe, 0))).max():.3g}")
x_up = quat.state_from_rotation(np.eye(3), d=[0.6, 0.3, 0.3, 0.3], omega_body=[0.1, 0, 0])
print("quaternion form at rail 1 vertical:", np.array(quat.f(x_up, 0)).ravel().round(4))
assert np.all(np.isfinite(np.array(quat.f(x_up, 0))))
