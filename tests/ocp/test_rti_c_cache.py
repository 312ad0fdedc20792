"""The C controller's cache is checked before it is trusted, like ocp.compile's."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np

from ocp.examples import DoubleIntegrator
from ocp.problem import Problem
from ocp.rti_c import CondensedRtiController
from ocp.transcription import MultipleShooting, transcribe


def _controller():
    model = DoubleIntegrator()
    problem = Problem(model=model, horizon=1.0, intervals=5, lbu=[-1.0], ubu=[1.0],
                      stage_residual=lambda x, u, r: ca.vertcat(x[0] - r[0], 0.1 * u[0]), n_ref=1)
    return CondensedRtiController(transcribe(problem, MultipleShooting(substeps=1)))


def _torques(ctrl):
    ctrl.reset()
    return np.array([ctrl.step([0.5, 0.0], np.zeros((6, 1))).u for _ in range(3)])


def test_damaged_library__is_rebuilt_with_a_warning_and_gives_the_same_torques(
        tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("SPHEREROBOT_CACHE", str(tmp_path))
    # The first build in another process: a library loaded here must not be changed under us.
    code = ("import json, sys; sys.path.insert(0, %r); import test_rti_c_cache as t; "
            "print(json.dumps(t._torques(t._controller()).tolist()))") % str(Path(__file__).parent)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=600, env={**os.environ})
    good = np.array(json.loads(out.stdout.strip().splitlines()[-1]))
    libs = list(tmp_path.rglob("rti_c_*.so"))
    objs = list(tmp_path.rglob("part_*.o"))
    assert libs and objs
    for path in (*libs, *objs):
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0xFF  # one changed byte
        path.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING, logger="ocp.compile"):
        again = _torques(_controller())
    assert sum("damaged" in r.getMessage() for r in caplog.records) == len(libs) + len(objs)
    np.testing.assert_allclose(again, good, rtol=0, atol=1e-14)
    assert np.abs(good).max() > 1e-3
