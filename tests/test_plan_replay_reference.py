"""A plan replayed on another model: the paper's own Lagrangian with multipliers (the tests'
independent reference), integrated by SciPy, lands where the plan says.

This is how a user checks a plan against a model of their own: only the plan's torques, its
time grid and its start go across; the reference shares no code with the planner's model.
"""

from __future__ import annotations

import numpy as np
import pytest
from reference_lagrange import LagrangeReference, RefParams
from scipy.integrate import solve_ivp

from ocp.rolling import RollTask, build_planner
from sphererobot.geometry import quaternion_to_euler


@pytest.fixture(scope="module")
def planned(robot):
    # A tilted rest pose (balanced masses), so that Euler angles are valid along the roll.
    start = robot.state_from_euler([0.3, 1.2, -0.4, 0.0, 0.0, 0.45, 0.45, 0.45, 0.45], [0] * 7)
    plan = build_planner(robot, RollTask(target=(1.0, 0.5), horizon=4.0)).solve(start)
    assert plan.success, plan.result.status
    return robot, plan


def test_plan__replayed_on_the_independent_lagrange_model_reaches_the_target(planned):
    robot, plan = planned
    ref = LagrangeReference(RefParams.from_robot_params(robot.params))
    r = plan.result
    x0 = r.x[0]
    q0 = np.concatenate([quaternion_to_euler(x0[0:4]), x0[4:10]])
    y0 = np.concatenate([q0, np.zeros(9)])  # at rest

    def rhs(t, y, tau):
        qdd = ref.solve(y[:9], y[9:], tau)[0]
        return np.concatenate([y[9:], qdd])

    y = y0
    for k in range(r.u.shape[0]):
        sol = solve_ivp(rhs, (r.t[k], r.t[k + 1]), y, args=(r.u[k],), method="DOP853",
                        rtol=1e-11, atol=1e-11)
        assert sol.success
        y = sol.y[:, -1]
    end = y[3:5]
    assert np.linalg.norm(end - np.array([1.0, 0.5])) < 1e-2
    assert np.linalg.norm(end - r.x[-1, 4:6]) < 1e-2
    # The masses stayed where the plan put them (inside the rails).
    np.testing.assert_allclose(y[5:9], r.x[-1, 6:10], atol=1e-2)
