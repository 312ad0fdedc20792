"""``sphererobot export --functions``: only the Functions asked for, and one-line errors."""

import json
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from sphererobot import RobotParams, SphereRobot
from sphererobot.cli import run


def test_export_cli__functions_f_writes_f_alone(tmp_path, capsys):
    assert run(["export", "--out", str(tmp_path), "--functions", "f"]) == 0
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert list(manifest["functions"]) == ["sphererobot_f"]
    assert sorted(p.name for p in tmp_path.glob("*.casadi")) == ["sphererobot_f.casadi"]
    c_source = (tmp_path / "sphererobot.c").read_text()
    assert "sphererobot_jac_f" not in c_source and "sphererobot_F(" not in c_source
    # f alone is tens of kB of C, not the megabytes of all four.
    assert len(c_source) < 200_000
    f = ca.Function.load(str(tmp_path / "sphererobot_f.casadi"))
    robot = SphereRobot(RobotParams.paper())
    x = robot.state_from_rotation([1, 0, 0, 0], d=[0.02, 0.04, 0.06, 0.08],
                                  omega_body=(0.3, -0.2, 0.1))
    np.testing.assert_allclose(np.array(f(x, [0.1, 0, 0, -0.1], robot.p_default)),
                               np.array(robot.f(x, [0.1, 0, 0, -0.1])), rtol=0, atol=1e-14)
    assert "sphererobot_f" in capsys.readouterr().out


def test_export_cli__functions_list_writes_each_named(tmp_path):
    assert run(["export", "--out", str(tmp_path), "--functions", "F,f", "--substeps", "1"]) == 0
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert set(manifest["functions"]) == {"sphererobot_f", "sphererobot_F"}


@pytest.mark.parametrize("value, fragment", [
    ("f,g", "unknown function 'g'; allowed: f, F, jac_f, jac_F"),
    ("", "unknown function ''"),
    ("f,f", "names a function twice"),
])
def test_export_cli__bad_functions_give_one_line_and_exit_2(tmp_path, value, fragment):
    proc = subprocess.run([sys.executable, "-c", "from ocp.cli import main; main()", "export",
                           "--functions", value, "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0], proc.stderr
    assert not (tmp_path / "o").exists()
