"""The MuJoCo plant from the command line: mpc --plant mujoco and plan --verify mujoco."""

from __future__ import annotations

import json

import pytest

from ocp.cli import commands
from sphererobot.cli import run

pytest.importorskip("mujoco")


def _run(argv):
    return run(argv, extra=commands())


def test_plan_verify_mujoco__replays_the_plan_in_mujoco_and_lands_within_1mm(tmp_path):
    assert _run(["plan", "--to", "1,0.5", "--verify", "mujoco",
                 "--out", str(tmp_path)]) == 0
    v = json.loads((tmp_path / "plan.json").read_text())["verify"]
    assert v["engine"] == "mujoco"
    assert v["miss_to_target_m"] < 1e-3
    assert v["slip_time_s"] == 0.0  # the paper preset's friction holds this roll


def test_mpc_plant_mujoco__tracks_and_reports_the_slip_at_low_friction(tmp_path):
    assert _run(["mpc", "--path", "circle", "--duration", "2", "--plant", "mujoco",
                 "--friction", "0.1", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "mpc.json").read_text())
    assert data["settings"]["plant"] == "MujocoPlant"
    fig = data["settings"]["plant_figures"]
    assert fig["slip_time_s"] > 0.01 and fig["max_slip_speed_m_s"] > 1e-3
    assert fig["friction"] == 0.1
    # The slipped distance lies between the tolerance's and the top speed's over the slip time.
    assert fig["slip_tolerance_m_s"] * fig["slip_time_s"] <= fig["slip_distance_m"] \
        <= fig["max_slip_speed_m_s"] * fig["slip_time_s"]
    assert data["rms_tracking_error_m"] < 0.05 and data["solver_failures"] == 0


def test_mpc_friction_without_mujoco__is_one_line_and_exit_2(tmp_path, capsys):
    assert _run(["mpc", "--friction", "0.1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--friction needs --plant mujoco" in err[0]
    assert not (tmp_path / "o").exists()


def test_simulate_engine_mujoco__agrees_with_the_model_under_constant_torques(tmp_path):
    import numpy as np

    common = ["simulate", "--duration", "1", "--euler", "0,1.2,0", "--d", "0.6,0.3,0.3,0.3",
              "--tau", "0.3,0,0,-0.3"]
    assert _run([*common, "--engine", "mujoco", "--out", str(tmp_path / "mj")]) == 0
    assert _run([*common, "--out", str(tmp_path / "model")]) == 0
    mj = np.load(tmp_path / "mj" / "trajectory.npz")["position"]
    model = np.load(tmp_path / "model" / "trajectory.npz")["position"]
    # The model's run ends where a mass reaches its rail end (its last sample is that instant,
    # off the grid); MuJoCo's stops take it there.
    n = model.shape[0] - 1
    model = model[:n]
    assert n > 20
    assert np.abs(model[-1] - model[0]).max() > 1e-3  # it rolls
    assert np.abs(mj[:n] - model).max() < 1e-5


def test_simulate_engine_mujoco__needs_the_quaternion_form(tmp_path, capsys):
    assert _run(["simulate", "--engine", "mujoco", "--orientation", "euler", "--euler",
                 "0,1.2,0", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--engine mujoco needs --orientation quaternion" in err[0]
