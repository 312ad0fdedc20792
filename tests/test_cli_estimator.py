"""The sensor loop from the command line: mpc --estimator ekf|mhe --sensors ..."""

from __future__ import annotations

import json

import pytest

from ocp.cli import commands
from sphererobot.cli import run


def _run(argv):
    return run(argv, extra=commands())


@pytest.mark.parametrize("estimator", ["ekf", "mhe"])
def test_mpc_estimator__tracks_on_the_estimate_and_records_its_errors(tmp_path, estimator):
    out = tmp_path / estimator
    assert _run(["mpc", "--path", "circle", "--duration", "2", "--estimator", estimator,
                 "--sensors", "imu,encoders,position:10", "--out", str(out)]) == 0
    data = json.loads((out / "mpc.json").read_text())
    assert data["estimator"] == estimator
    # The estimate is close to the truth but not the truth (so the loop really used it).
    assert 1e-5 < data["rms_position_error_m"] < 0.02
    assert data["rms_orientation_error_rad"] < 0.02
    assert data["rms_tracking_error_m"] < 0.04 and data["solver_failures"] == 0
    assert data["estimator_time_median_s"] > 0
    assert (out / "estimation.png").stat().st_size > 10_000


def test_mpc_estimator_with_noise__is_one_line_and_exit_2(tmp_path, capsys):
    assert _run(["mpc", "--estimator", "ekf", "--noise", "0.001",
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--noise is for --estimator truth" in err[0]


def test_mpc_unknown_sensor__is_one_line_and_exit_2(tmp_path, capsys):
    assert _run(["mpc", "--estimator", "ekf", "--sensors", "imu,lidar",
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "lidar" in err[0]


def test_identify__is_a_command(capsys):
    with pytest.raises(SystemExit) as exc:
        _run(["identify", "--help"])
    assert exc.value.code == 0
    assert "--fit" in capsys.readouterr().out
