"""The ``sphererobot simulate`` command: Figure 4 and the error paths."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from sphererobot.cli import run

CLI = [sys.executable, "-c", "from ocp.cli import main; main()"]


def test_simulate_fig4__writes_figures_and_holds_energy_and_rolling(tmp_path, capsys):
    assert run(["simulate", "--scenario", "paper-fig4", "--out", str(tmp_path)]) == 0
    for name in ("path.png", "energy.png", "residual.png", "trajectory.csv", "summary.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    summary = json.loads((tmp_path / "summary.json").read_text())
    # Masses held by the motors do no work: the energy is constant (docs/physics.md, item 5b).
    assert summary["energy_drift"] < 1e-8
    assert summary["max_abs_rolling_residual"] < 1e-10
    assert summary["stop_reason"] is None
    assert abs(summary["energy_initial_J"] - 99.683) < 1e-3
    # Eq. (33) as printed breaks rolling; the run says it made the state consistent.
    assert any("break rolling" in n for n in summary["notes"])
    data = np.loadtxt(tmp_path / "trajectory.csv", delimiter=",", skiprows=1)
    assert data.shape == (1001, 1 + 16 + 4 + 3)
    np.testing.assert_allclose(data[-1, 0], 10.0)
    # Mass 1 stays on the shell, the others at the centre.
    np.testing.assert_allclose(data[:, 1 + 5], 1.0, atol=1e-9)
    # The sphere starts rolling at the consistent velocity (-2 pi, 2 pi) m/s.
    v0 = (data[1, 4:6] - data[0, 4:6]) / 0.01
    np.testing.assert_allclose(v0, [-2 * np.pi, 2 * np.pi], rtol=0.05)


def test_simulate_general__stops_when_a_mass_reaches_its_rail_end(tmp_path):
    # A small outward torque on mass 1 (pointing up) cannot hold it against gravity.
    assert run(["simulate", "--tau", "0.1,0,0,0", "--duration", "2", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stop_reason"].startswith("mass 1 reached rail_min")
    assert summary["duration_s"] < 2.0
    data = np.loadtxt(tmp_path / "trajectory.csv", delimiter=",", skiprows=1)
    d = data[:, 1 + 6:1 + 10]
    assert d.min() >= -1e-8 and d.max() <= 1.0 + 1e-8


@pytest.mark.parametrize("argv, fragment", [
    (["--scenario", "nope"], "unknown scenario 'nope'"),
    (["--preset", "huge"], "unknown preset 'huge'"),
    (["--duration", "-1"], "--duration '-1' must be a finite number > 0"),
    (["--euler", "nan,0,0"], "must be finite"),
    (["--d", "0.5,0.5,0.5,1.5"], "d4=1.5 is outside the rail range"),
    (["--tau", "1,2"], "needs 4 comma-separated numbers"),
    (["--orientation", "matrix"], "allowed: quaternion, euler"),
])
def test_simulate__bad_value_gives_one_line_and_exit_2(tmp_path, argv, fragment):
    proc = subprocess.run([*CLI, "simulate", *argv, "--out", str(tmp_path / "o")],
                          capture_output=True, text=True)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert fragment in lines[0]
    assert "Traceback" not in proc.stderr
