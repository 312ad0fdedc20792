"""Obstacles: constraints between the shooting nodes (the OCP core), the loaders, and plans
that keep the shell clear of keep-out discs."""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest

from ocp.examples import DoubleIntegrator
from ocp.problem import Problem
from ocp.rolling.planning import RollTask, build_planner, holding_slope
from ocp.rolling.terrain import Obstacle, clearance, load_obstacles
from ocp.solvers import SolverOptions, build_solver
from ocp.transcription import MultipleShooting, transcribe
from sphererobot import RobotParams, simulate

DISC = (0.75, 0.05, 0.3)  # centre between the nodes x = 0.5 and x = 1.0 of the straight line


def _disc(x):
    return ((x[0] - DISC[0]) ** 2 + (x[1] - DISC[1]) ** 2) / DISC[2] ** 2 - 1


def _dense_distance(x, u, dt):
    """Distance from the disc's centre along the exact motion of the double integrator."""
    s = np.linspace(0.0, dt, 101)[:, None]
    pts = [xk[:2] + xk[2:] * s + 0.5 * uk * s**2 for xk, uk in zip(x[:-1], u)]
    return np.linalg.norm(np.vstack(pts) - DISC[:2], axis=1)


def _solve_passing_disc(substep: bool, compiled: bool = False):
    problem = Problem(
        model=DoubleIntegrator(dim=2), horizon=2.0, intervals=4, lbu=[-10] * 2, ubu=[10] * 2,
        stage_residual=lambda x, u, r: u, path_constraints=lambda x, u: _disc(x),
        lbg=[0.0], ubg=[np.inf],
        terminal_constraints=lambda x, r: x - ca.DM([2, 0, 0, 0]),
        substep_constraints=(lambda x: _disc(x)) if substep else None)
    tr = transcribe(problem, MultipleShooting(substeps=4, compiled=compiled,
                                              expand=not compiled))
    solver = build_solver(tr, SolverOptions(solver="ipopt", hessian="gauss-newton"))
    guess = tr.pack(np.array([[k / 2, 0.5 * k * (4 - k) / 4, 0, 0] for k in range(5)]),
                    np.zeros((4, 2)))
    return tr, solver.solve(np.zeros(4), initial_guess=guess)


def test_substep_constraints__keep_the_motion_clear_between_nodes_not_only_at_them():
    _, nodes_only = _solve_passing_disc(substep=False)
    tr, between = _solve_passing_disc(substep=True)
    assert nodes_only.success and between.success
    # At the nodes alone the straight line is feasible: it cuts through the disc between them.
    assert _dense_distance(nodes_only.x, nodes_only.u, 0.5).min() < 0.5 * DISC[2]
    # With the constraint at the 3 inner RK4 sub-steps the chords between them are short:
    # the exact motion enters the disc by at most a few per cent of its radius.
    assert _dense_distance(between.x, between.u, 0.5).min() > 0.95 * DISC[2]
    g = np.array(tr.g_function(tr.pack(between.x, between.u), tr.parameters(np.zeros(4))))
    # 4 nodes and 4 x 3 sub-steps, each row clear (h >= 0) at the solution.
    assert np.sum(np.isinf(tr.ubg)) == 4 + 12
    assert np.all(g.ravel() >= tr.lbg - 1e-7)


def test_substep_constraints__compiled_jacobian_evaluates_them_at_the_actual_substeps():
    tr_c, res_c = _solve_passing_disc(substep=True, compiled=True)
    tr_e, res_e = _solve_passing_disc(substep=True, compiled=False)
    rng = np.random.default_rng(3)
    w = tr_e.pack(res_e.x, res_e.u) + 0.1 * rng.normal(size=tr_e.nw)
    p = tr_e.parameters(np.zeros(4))
    jc = np.array(ca.DM(tr_c.jac_g_function(w, p)[1]))
    je = np.array(ca.DM(tr_e.jac_g_function(w, p)[1]))
    np.testing.assert_allclose(jc, je, atol=1e-9)
    np.testing.assert_allclose(res_c.x, res_e.x, atol=1e-6)


def test_loaders__json_and_csv_give_the_same_obstacles(tmp_path):
    obs = [Obstacle(x=1.0, y=2.0, radius=0.3), Obstacle(x=-1.5, y=0.5, radius=0.2)]
    (tmp_path / "o.json").write_text(json.dumps({"obstacles": [o.to_dict() for o in obs]}))
    (tmp_path / "o.csv").write_text("x,y,radius\n1,2,0.3\n-1.5,0.5,0.2\n")
    assert load_obstacles(tmp_path / "o.json") == tuple(obs)
    assert load_obstacles(tmp_path / "o.csv") == tuple(obs)


@pytest.mark.parametrize(("text", "suffix", "match"), [
    ("x,y\n1,2\n", ".csv", "columns x, y, radius"),
    ("[[1, 2, -0.1]]", ".json", "radius=-0.1"),
    ("{", ".json", "not valid JSON"),
    ("[]", ".txt", "suffix"),
])
def test_loaders__bad_files_say_what_is_wrong(tmp_path, text, suffix, match):
    path = tmp_path / f"o{suffix}"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_obstacles(path)


@pytest.fixture(scope="module")
def paper_planner(robot):
    # 4 sub-steps and a rail range inside the rails: the open-loop replay stays on the plan.
    task = RollTask(target=(3.0, 0.0), horizon=6.0, substeps=4, rail_range=(0.05, 0.95),
                    obstacles=(Obstacle(x=1.5, y=0.1, radius=0.2),))
    return robot, build_planner(robot, task)


def test_plan__goes_around_an_obstacle_on_the_straight_line(paper_planner):
    robot, planner = paper_planner
    plan = planner.solve()
    assert plan.success, plan.message
    obs, R = planner.task.obstacles, robot.params.radius
    ix, iy = robot.index("x"), robot.index("y")
    assert clearance(obs, plan.result.x[:, [ix, iy]], R).min() > -1e-6
    # The torques replayed by cvodes on a fine grid: the shell stays clear between nodes.
    r = plan.result
    t = np.linspace(0.0, r.t[-1], 40 * 25 + 1)
    sim = simulate(robot, plan.start, np.repeat(r.u, 25, axis=0), t, rtol=1e-11, atol=1e-11)
    assert sim.stop_reason is None
    assert clearance(obs, sim.position, R).min() > -2e-3
    # ... which the straight line would not: it passes the disc's centre at 0.1 m.
    assert abs(np.interp(1.5, sim.position[:, 0], sim.position[:, 1])) > 1.0


@pytest.mark.parametrize("what", ["start", "target"])
def test_plan__start_or_target_inside_an_obstacle_is_refused(paper_planner, what):
    robot, planner = paper_planner
    if what == "target":
        with pytest.raises(ValueError, match=r"target \(3, 0\) m is inside obstacle 1"):
            build_planner(robot, RollTask(target=(3.0, 0.0),
                                          obstacles=(Obstacle(x=3.5, y=0.0, radius=0.1),)))
    else:
        x0 = robot.state_from_rotation(np.eye(3), position=(1.0, 0.0))
        with pytest.raises(ValueError, match=r"start \(1, 0\) m is inside obstacle 1"):
            planner.solve(x0)


def test_tracker__keeps_clear_of_an_obstacle_the_reference_runs_into(robot):
    from ocp.rolling.references import line
    from ocp.rolling.tracking import TrackingSpec, build_tracker, track

    obs = (Obstacle(x=1.5, y=1.1, radius=0.2),)
    reference = line(3.0, speed=0.4)
    t = np.linspace(0.0, 9.0, 181)
    R = robot.params.radius
    # The reference passes 0.1 m inside the keep-out of the centre.
    assert clearance(obs, reference.position(t), R).min() < -0.09
    tracker = build_tracker(robot, TrackingSpec(obstacles=obs))
    result = track(tracker, reference, duration=9.0, progress=False)
    assert not np.any(~result.success)
    # Soft, with a heavy weight: the robot stays clear to about a millimetre, and tracks
    # the rest of the line (it ends near the reference's end).
    assert clearance(obs, result.position, R).min() > -3e-3
    assert np.linalg.norm(result.position[-1] - reference.position(9.0)) < 0.05


@pytest.mark.parametrize(("argv", "match"), [
    (["plan", "--to", "3,0", "--obstacle", "0.5,0,0.1"], "start (0, 0) m is inside obstacle 1"),
    (["plan", "--to", "3,0", "--obstacle", "3.5,0,0.1"], "target (3, 0) m is inside obstacle"),
    (["plan", "--to", "3,0", "--obstacle", "2,2,-1"], "radius=-1.0 must be > 0"),
    (["plan", "--to", "3,0", "--slope", "70"], "slope_deg=70.0 must be in [0, 60]"),
    (["plan", "--to", "3,0", "--slope", "1,2,3"], "DEG or DEG,HEADING"),
    (["mpc", "--obstacle", "0,0,0.5"], "start (0, 0) m is inside obstacle 1"),
])
def test_cli__bad_terrain_is_one_line_and_exit_2(tmp_path, capsys, argv, match):
    from ocp.cli import commands
    from sphererobot.cli import run

    assert run([*argv, "--out", str(tmp_path / "o")], extra=commands()) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and match in lines[0], lines
    assert not (tmp_path / "o").exists()


def test_cli__plan_on_a_slope_too_steep_exits_1_with_the_bound_and_writes_its_files(tmp_path,
                                                                                      capsys):
    from ocp.cli import commands
    from sphererobot.cli import run

    out = tmp_path / "o"
    assert run(["plan", "--to", "1,0", "--slope", "10,45", "--out", str(out)],
               extra=commands()) == 1
    err = capsys.readouterr().err
    # asin(delta / R) with the masses 1 % of the span from the stops (the plan's default).
    p = RobotParams.paper()
    span = p.rail_max - p.rail_min
    bound = holding_slope(p, (p.rail_min + 0.01 * span, p.rail_max - 0.01 * span))
    assert "steeper than this design can hold" in err and f"{bound:.3g} deg" in err
    assert bound == pytest.approx(8.13, abs=0.01)
    data = json.loads((out / "plan.json").read_text())
    assert data["outcome"] == "infeasible" and data["floor"]["heading_deg"] == 45.0
