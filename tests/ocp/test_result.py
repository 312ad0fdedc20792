"""OcpResult save/load round trips and shapes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from ocp_cases import min_energy_problem

import ocp


@pytest.fixture(scope="module")
def result() -> ocp.OcpResult:
    return ocp.build_solver(ocp.transcribe(min_energy_problem(8))).solve(np.zeros(2))


def test_result__is_time_major_with_names(result: ocp.OcpResult) -> None:
    assert result.t.shape == (9,) and result.x.shape == (9, 2) and result.u.shape == (8, 1)
    assert result.state_names == ("q0", "v0") and result.control_names == ("a0",)
    assert result.t[-1] == pytest.approx(1.0)
    assert not result.x.flags.writeable


@pytest.mark.parametrize("suffix", [".npz", ".json"])
def test_save_load__round_trips(result: ocp.OcpResult, tmp_path: Path, suffix: str) -> None:
    (path,) = result.save(tmp_path / f"r{suffix}")
    loaded = ocp.OcpResult.load(path)
    for name in ("t", "x", "u", "w", "lam_x", "lam_g"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(result, name))
    for name in ("state_names", "control_names", "cost", "success", "status", "iterations",
                 "solve_time_s"):
        assert getattr(loaded, name) == getattr(result, name)


def test_save__without_suffix_writes_both(result: ocp.OcpResult, tmp_path: Path) -> None:
    written = result.save(tmp_path / "r")
    assert sorted(p.suffix for p in written) == [".json", ".npz"]
    assert all(p.exists() for p in written)


def test_save__bad_suffix_raises(result: ocp.OcpResult, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="'.csv'"):
        result.save(tmp_path / "r.csv")
