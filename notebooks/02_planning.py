# %% [markdown]
# # 02 Planning rolls
#
# The planner chooses the four motor torques over a horizon so that the robot rolls from rest
# to rest, every mass stays inside its rail range (at the RK4 sub-steps too) and
# `|tau_i| <= torque_limit`. The default solver is IPOPT with a Gauss-Newton Hessian on a
# multiple-shooting transcription whose RK4 step is compiled to C once and cached.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

from ocp.rolling import RollTask, build_planner, replay
from ocp.rolling.plots import plan_figure
from sphererobot import RobotParams, SphereRobot

QUICK = os.environ.get("SPHEREROBOT_QUICK") == "1"
robot = SphereRobot(RobotParams.paper(), "quaternion")

# %% [markdown]
# ## Point to point: (0, 0) to (2, 0) m in 4 s

# %%
planner = build_planner(robot, RollTask(target=(2.0, 0.0), horizon=4.0, rail_range=(0, 0.9)))
plan = planner.solve()
r = plan.result
print(r.status, r.iterations, f"{r.solve_time_s:.3f} s", "objective", round(r.cost, 4))
check = replay(plan)
print("replayed through cvodes: miss", check["miss_to_target_m"])
assert plan.success and check["miss_to_target_m"] < 1e-2
fig = plan_figure(plan, robot=robot)

# %% [markdown]
# ## Through a waypoint

# %%
wp = build_planner(robot, RollTask(target=(1.0, 1.0), horizon=5.0, waypoints=((1.0, 0.0),))).solve()
print(wp.result.status, "passes", wp.result.x[planner.transcription.problem.intervals // 2,
                                            [robot.index("x"), robot.index("y")]].round(3))
assert wp.success
fig = plan_figure(wp, robot=robot)

# %% [markdown]
# ## Minimum time (exact Hessian: Gauss-Newton stalls on the free horizon)

# %%
if not QUICK:
    mt = build_planner(robot, RollTask(target=(1.0, 1.0), minimum_time=True)).solve()
    print(mt.result.status, f"shortest horizon {mt.result.t[-1]:.3f} s")
    assert mt.success
    fig = plan_figure(mt, robot=robot)

# %% [markdown]
# ## No slip
# With `no_slip=True` the friction force the roll needs stays inside the friction cone,
# `|F_t| <= mu N`, at every node.

# %%
ns = build_planner(robot, RollTask(target=(1.0, 0.0), horizon=4.0, no_slip=True)).solve()
friction, normal = robot.contact_force.map(ns.result.u.shape[0])(ns.result.x[:-1].T, ns.result.u.T)
ratio = np.linalg.norm(np.array(friction), axis=0) / np.array(normal).ravel()
print("largest |F_t| / N:", ratio.max().round(4), "mu:", robot.params.friction_coefficient)
assert ns.success and ratio.max() <= robot.params.friction_coefficient + 1e-6
fig = plan_figure(ns, robot=robot)
fig, ax = plt.subplots(figsize=(7, 3))
ax.step(ns.result.t[:-1], ratio, where="post", label="|F_t| / N at the nodes")
ax.axhline(robot.params.friction_coefficient, color="k", ls="--", label="mu")
ax.set(xlabel="t [s]", ylabel="friction / normal force", title="Friction the roll needs")
ax.legend(loc="best", framealpha=0.85)
ax.grid(True, alpha=0.3)

# %% [markdown]
# ## What is infeasible, and why
# The masses can move the centre of mass at most about 0.13 R from the centre (two masses at the
# end of their rails): that caps the acceleration near 0.1 g. Three metres rest to rest in 4 s
# is beyond it, and the planner says so instead of returning a bad plan.

# %%
far = build_planner(robot, RollTask(target=(3.0, 0.0), horizon=4.0, rail_range=(0, 0.9))).solve()
print(far.success, far.message)
assert not far.success and "infeasible" in far.message
