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
    assert data["rms_tracking_error_m"] < 0.05 and data["solver_failures"] == 0


def test_mpc_friction_without_mujoco__is_one_line_and_exit_2(tmp_path, capsys):
    assert _run(["mpc", "--friction", "0.1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--friction needs --plant mujoco" in err[0]
    assert not (tmp_path / "o").exists()
