"""sphererobot export --controller: the tracker's real-time iteration as C that builds and runs."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from ocp.cli import commands
from sphererobot.cli import run


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("make") is None or shutil.which("gcc") is None,
                    reason="needs make and gcc")
def test_export_controller__writes_c_that_builds_and_runs_the_closed_loop(tmp_path):
    out = tmp_path / "ctl"
    assert run(["export", "--controller", "--out", str(out)], extra=commands()) == 0
    for name in ("main.c", "rti_controller.h", "Makefile", "README.txt", "scenario.txt"):
        assert (out / name).stat().st_size > 0, name
    subprocess.run(["make", "-s", "-j2"], cwd=out, check=True, timeout=600)
    proc = subprocess.run(["./closed_loop", "scenario.txt"], cwd=out, capture_output=True,
                          text=True, timeout=120, check=True)
    rows = [ln.split() for ln in proc.stdout.splitlines() if ln and ln[0].isdigit()]
    assert len(rows) >= 50  # one line per closed-loop step


def test_export_controller__refuses_the_euler_form(tmp_path, capsys):
    assert run(["export", "--controller", "--orientation", "euler", "--out",
                str(tmp_path / "o")], extra=commands()) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--controller needs --orientation quaternion" in err[0]
