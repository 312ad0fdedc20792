# %% [markdown]
# # 03 Tracking a path with MPC
#
# The controller is built once; each period it takes the measured state and the reference over
# the horizon, starts from its previous solution shifted by one interval, and returns the
# torques. The plant is never the predictor: a cvodes simulation with its own parameters, end
# stops on the rails, measurement noise and a push.

# %%
import os

from ocp.rolling import figure_eight
from ocp.rolling.tracking import TrackingSpec, build_tracker, mismatched, track
from ocp.rolling.tracking_plots import save_tracking_figures
from sphererobot import RobotParams, SphereRobot

QUICK = os.environ.get("SPHEREROBOT_QUICK") == "1"
duration = 3.0 if QUICK else 12.0
robot = SphereRobot(RobotParams.paper(), "quaternion")
tracker = build_tracker(robot, TrackingSpec(scheme="rti"))
reference = figure_eight(0.6, speed=0.3)

# %% [markdown]
# ## A figure-eight with 10 % mismatch, 1 mm noise and a push

# %%
result = track(tracker, reference, duration=duration, plant_params=mismatched(robot.params, 0.1),
               noise=1e-3, push=(2.0, 3.0, 0.0), progress=False)
m = result.metrics()
print({k: round(v, 5) if isinstance(v, float) else v for k, v in m.items()})
assert m["solver_failures"] == 0 and m["rms_tracking_error_m"] < 0.05
save_tracking_figures(result, "mpc_notebook_out")

# %% [markdown]
# ## Timing of the two schemes
# The real-time iteration does one Gauss-Newton SQP step (one HPIPM QP) per period; the full
# scheme solves to tolerance with IPOPT each period.

# %%
full = build_tracker(robot, TrackingSpec(scheme="full"))
res_full = track(full, reference, duration=1.0 if QUICK else 4.0, progress=False)
for name, r in (("rti", result), ("full", res_full)):
    mm = r.metrics()
    print(f"{name}: median {1e3 * mm['step_time_median_s']:.2f} ms, "
          f"max {1e3 * mm['step_time_max_s']:.2f} ms, RMS {1e3 * mm['rms_tracking_error_m']:.1f} mm")
assert result.metrics()["step_time_median_s"] < res_full.metrics()["step_time_median_s"]
