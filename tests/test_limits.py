"""Sizes and durations have documented limits, checked before any work: one line naming the
limit and exit 2; runs that would do nothing are refused."""

from __future__ import annotations

import re

import numpy as np
import pytest

from ocp.cli import commands
from ocp.closed_loop import run_loop
from ocp.rolling.references import MAX_EXTENT, PathReference, polyline
from sphererobot.cli import LIMITS, run


def cli(argv) -> int:
    return run(argv, extra=commands())


@pytest.mark.parametrize("argv, fragment", [
    (["simulate", "--duration", "1e9"], "<= 3600 (the limit)"),
    (["simulate", "--duration", "1e308"], "<= 3600 (the limit)"),
    (["simulate", "--duration", "100", "--dt", "1e-4"], "the limit is 400000"),
    (["simulate", "--rates", "0,1e6,0"], "within +-1000 (the limit)"),
    (["simulate", "--tau", "1e9,0,0,0"], "within +-1000 (the limit)"),
    (["plan", "--to", "1e308,0"], "within +-1000 (the limit)"),
    (["plan", "--to", "1,0", "--intervals", "10000"], "<= 500 (the limit)"),
    (["plan", "--to", "1,0", "--horizon", "1000"], "<= 120 (the limit)"),
    (["plan", "--to", "1,0", "--substeps", "1000"], "<= 8 (the limit)"),
    (["plan", "--to", "1,0", "--intervals", "500", "--substeps", "5"], "the limit is 2000"),
    (["plan", "--to", "1,0", "--horizon", "100"], "needs 32 RK4 sub-steps per interval"),
    (["mpc", "--horizon", "10000"], "<= 200 (the limit)"),
    (["mpc", "--duration", "1e308"], "<= 3600 (the limit)"),
    (["mpc", "--rate", "0.01"], ">= 1 and <= 1000 (the limit)"),
    (["mpc", "--rate", "1000", "--duration", "3600"], "the limit is 200000"),
    (["mpc", "--speed", "1e6"], "<= 10 (the limit)"),
    (["mpc", "--radius", "1e300"], "<= 1000 (the limit)"),
    (["mpc", "--push", "2,1e9,0"], "beyond the limit 1000 N"),
    (["animate", "x.npz", "--fps", "1e308"], "<= 240 (the limit)"),
    (["animate", "x.npz", "--max-frames", "1000000"], "<= 10000 (the limit)"),
    (["export", "--substeps", "100000"], "<= 100 (the limit)"),
    (["demo", "--duration", "1e9"], "<= 600 (the limit)"),
])
def test_cli_limits__refused_up_front_with_one_line_naming_the_limit(tmp_path, capsys, argv,
                                                                     fragment, no_work):
    out = tmp_path / ("o.gif" if argv[0] == "animate" else "o")
    code = cli([*argv, "--out", str(out)])
    assert no_work == []  # refused before any build or solve
    assert code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), lines
    assert fragment in lines[0]
    assert not out.exists()


@pytest.mark.parametrize("argv, fragment", [
    (["mpc", "--duration", "0.01"], "no control step; the run would do nothing"),
    (["mpc", "--duration", "5", "--push", "6,1,0"], "after the end of the run"),
])
def test_cli__runs_that_would_do_nothing_are_refused(tmp_path, capsys, argv, fragment):
    assert cli([*argv, "--out", str(tmp_path / "o")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0]


def test_limits__are_shown_in_the_help(capsys):
    with pytest.raises(SystemExit):
        cli(["mpc", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"limit {LIMITS['mpc_horizon']}" in text and "1 to 1000" in text


def test_path_reference__beyond_the_extent_limit_is_refused():
    # A path of length 1e300 gave a reference that never moved and "RMS 0.0 mm".
    with pytest.raises(ValueError, match=re.escape(f"the limit is {MAX_EXTENT:g} m")):
        polyline([[0, 0], [1e300, 0]], speed=0.3)
    ref = polyline([[0, 0], [0.9 * MAX_EXTENT, 0]], speed=0.3)
    assert ref.position(10.0)[0] > 2.0  # it moves


def test_path_reference__speed_above_the_limit_is_refused():
    with pytest.raises(ValueError, match="above the limit 100 m/s"):
        PathReference(points=np.array([[0, 0], [1, 0]]), speed=1e9)


def test_run_loop__no_steps_is_refused():
    with pytest.raises(ValueError, match="steps=0 must be an integer >= 1"):
        run_loop(x0=np.zeros(2), steps=0, dt=0.1, control=None, plant=None,
                 measure=lambda x: x)
