"""``sphererobot export``: generated C compiled with gcc and serialized Functions, against Python."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from sphererobot.cli import run
from sphererobot.export import export
from sphererobot.model import SphereRobot
from sphererobot.params import RobotParams

NAMES = ("sphererobot_f", "sphererobot_F", "sphererobot_jac_f", "sphererobot_jac_F")

# A driver that uses only the CasADi C API: work sizes from NAME_work, sizes of the inputs and
# outputs from NAME_sparsity_in/out, inputs read from stdin, outputs printed with %.17g.
DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "sphererobot.h"

typedef int (*eval_t)(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int);
typedef int (*work_t)(casadi_int*, casadi_int*, casadi_int*, casadi_int*);
typedef casadi_int (*count_t)(void);
typedef const casadi_int* (*sp_t)(casadi_int);
typedef struct { const char* name; eval_t eval; work_t work; count_t n_in, n_out;
                 sp_t sp_in, sp_out; } fn_t;

#define FN(N) {#N, N, N##_work, N##_n_in, N##_n_out, N##_sparsity_in, N##_sparsity_out}
static const fn_t FNS[] = {FN(sphererobot_f), FN(sphererobot_F), FN(sphererobot_jac_f),
                           FN(sphererobot_jac_F)};

/* Non-zeros of a compressed sparsity: {nrow, ncol, 1} is the dense short form. */
static casadi_int nnz(const casadi_int* sp) {
  casadi_int ncol = sp[1];
  if (sp[2] == 1) return sp[0] * ncol;
  return sp[2 + ncol];
}

int main(int argc, char** argv) {
  const fn_t* f = NULL;
  for (size_t k = 0; k < sizeof FNS / sizeof FNS[0]; ++k)
    if (argc > 1 && strcmp(argv[1], FNS[k].name) == 0) f = &FNS[k];
  if (!f) { fprintf(stderr, "usage: driver NAME < inputs\n"); return 2; }
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  if (f->work(&sz_arg, &sz_res, &sz_iw, &sz_w)) return 3;
  const casadi_real** arg = calloc(sz_arg, sizeof *arg);
  casadi_real** res = calloc(sz_res, sizeof *res);
  casadi_int* iw = calloc(sz_iw + 1, sizeof *iw);
  casadi_real* w = calloc(sz_w + 1, sizeof *w);
  for (casadi_int i = 0; i < f->n_in(); ++i) {
    casadi_int n = nnz(f->sp_in(i));
    casadi_real* v = calloc(n + 1, sizeof *v);
    for (casadi_int j = 0; j < n; ++j)
      if (scanf("%lf", &v[j]) != 1) { fprintf(stderr, "short input\n"); return 4; }
    arg[i] = v;
  }
  for (casadi_int i = 0; i < f->n_out(); ++i) res[i] = calloc(nnz(f->sp_out(i)) + 1, sizeof **res);
  if (f->eval(arg, res, iw, w, 0)) { fprintf(stderr, "eval failed\n"); return 5; }
  for (casadi_int i = 0; i < f->n_out(); ++i) {
    casadi_int n = nnz(f->sp_out(i));
    printf("%lld\n", (long long) n);
    for (casadi_int j = 0; j < n; ++j) printf("%.17g\n", res[i][j]);
  }
  return 0;
}
"""


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("export")
    return export(out, preset="prototype", orientation="quaternion", substeps=2)


@pytest.fixture(scope="module")
def driver(exported):
    if shutil.which("gcc") is None:
        pytest.skip("gcc is not on PATH: cannot compile the generated C")
    out = exported.out_dir
    (out / "driver.c").write_text(DRIVER)
    exe = out / "driver"
    # -O0: the generated Jacobian of F is 160k lines; optimising it takes minutes for nothing.
    subprocess.run(["gcc", "-O0", "-std=c99", "-o", str(exe), str(out / "driver.c"),
                    str(out / "sphererobot.c"), "-lm"], check=True, capture_output=True,
                   cwd=out)
    return exe


def _random_inputs(robot: SphereRobot, rng) -> dict[str, np.ndarray]:
    p = robot.params
    q = rng.normal(size=4)
    x = robot.state_from_rotation(
        q, position=rng.normal(size=2), d=rng.uniform(p.rail_min, p.rail_max, 4),
        omega_body=rng.normal(size=3), d_dot=0.1 * rng.normal(size=4))
    tau = rng.uniform(-p.torque_limit, p.torque_limit, 4)
    return {"x": x, "x0": x, "tau": tau, "dt": np.array([0.02]), "p": robot.p_default}


def _call_c(exe, fn: ca.Function, inputs: dict) -> list[np.ndarray]:
    text = "\n".join(repr(float(v)) for i in range(fn.n_in())
                     for v in np.ravel(inputs[fn.name_in(i)]))
    proc = subprocess.run([str(exe), fn.name()], input=text, capture_output=True, text=True,
                          check=True, timeout=30)
    values = proc.stdout.split()
    outs, k = [], 0
    for i in range(fn.n_out()):
        n = int(values[k])
        assert n == fn.nnz_out(i) == fn.numel_out(i), (fn.name(), i, n)
        col = np.array(values[k + 1:k + 1 + n], dtype=float)
        outs.append(col.reshape(fn.size_out(i), order="F"))  # column-major
        k += 1 + n
    assert k == len(values)
    return outs


def _call_py(fn: ca.Function, inputs: dict) -> list[np.ndarray]:
    res = fn.call({fn.name_in(i): inputs[fn.name_in(i)] for i in range(fn.n_in())})
    return [np.array(res[fn.name_out(i)], dtype=float) for i in range(fn.n_out())]


def test_export__writes_c_header_casadi_files_readme_and_manifest(exported):
    out = exported.out_dir
    for name in ("sphererobot.c", "sphererobot.h", "README.txt", "manifest.json",
                 *(f"{n}.casadi" for n in NAMES)):
        assert (out / name).stat().st_size > 0, name
    header = (out / "sphererobot.h").read_text()
    for name in NAMES:
        assert (f"int {name}(const casadi_real** arg, casadi_real** res, casadi_int* iw, "
                f"casadi_real* w, int mem);") in header
        assert f"int {name}_work(" in header
    manifest = json.loads((out / "manifest.json").read_text())
    robot = SphereRobot(RobotParams.prototype(), "quaternion")
    assert manifest["state_names"] == list(robot.state_names)
    assert manifest["control_names"] == list(robot.control_names)
    assert manifest["nx"] == 17 and manifest["nu"] == 4
    assert RobotParams(**manifest["params"]) == RobotParams.prototype()
    jac = manifest["functions"]["sphererobot_jac_F"]
    assert [o["name"] for o in jac["outputs"]] == ["jac_xf_x0", "jac_xf_tau", "jac_xf_dt"]
    assert [o["shape"] for o in jac["outputs"]] == [[17, 17], [17, 4], [17, 1]]
    readme = (out / "README.txt").read_text()
    assert "State x (17): qw, qx, qy, qz, x, y, d1" in readme
    assert "sphererobot_jac_F: (x0[17], tau[4], dt[1], p[16]) -> (jac_xf_x0[17x17]" in readme
    assert "int NAME(const casadi_real** arg" in readme


@pytest.mark.parametrize("seed", [0, 1])
def test_generated_c__matches_the_python_functions_to_1e_12(exported, driver, seed):
    rng = np.random.default_rng(seed)
    robot = SphereRobot(RobotParams.prototype(), "quaternion", substeps=2)
    inputs = _random_inputs(robot, rng)
    # The model's own Functions are the reference: f, F, and Function.jacobian() of each.
    # The exported Jacobians are by every input but the parameters p (the last block).
    jf = robot.f.jacobian()(inputs["x"], inputs["tau"], inputs["p"], 0)[:-1]
    jF = robot.F.jacobian()(inputs["x"], inputs["tau"], inputs["dt"], inputs["p"], 0)[:-1]
    expected = {
        "sphererobot_f": [np.array(robot.f(inputs["x"], inputs["tau"]))],
        "sphererobot_F": [np.array(robot.F(inputs["x"], inputs["tau"], inputs["dt"]))],
        "sphererobot_jac_f": [np.array(j) for j in jf],
        "sphererobot_jac_F": [np.array(j) for j in jF],
    }
    for name in NAMES:
        fn = exported.functions[name]
        got = _call_c(driver, fn, inputs)
        assert len(got) == len(expected[name])
        for c_out, py_out in zip(got, expected[name], strict=True):
            assert c_out.shape == py_out.shape
            scale = max(1.0, np.abs(py_out).max())
            np.testing.assert_allclose(c_out, py_out, rtol=0, atol=1e-12 * scale,
                                       err_msg=name)
        # The dynamics are not trivial at a random state (so the check can fail).
        assert np.abs(got[0]).max() > 1e-3, name


def test_serialized_functions__load_back_equal_to_the_originals(exported):
    rng = np.random.default_rng(2)
    robot = SphereRobot(RobotParams.prototype(), "quaternion")
    inputs = _random_inputs(robot, rng)
    for name in NAMES:
        original = exported.functions[name]
        loaded = ca.Function.load(str(exported.out_dir / f"{name}.casadi"))
        assert loaded.name() == name
        assert loaded.name_in() == original.name_in()
        assert loaded.name_out() == original.name_out()
        for a, b in zip(_call_py(loaded, inputs), _call_py(original, inputs), strict=True):
            np.testing.assert_array_equal(a, b)


def test_export_cli__euler_writes_the_euler_layout(tmp_path, capsys):
    assert run(["export", "--out", str(tmp_path), "--orientation", "euler",
                "--substeps", "1"]) == 0
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["state_names"][:3] == ["phi", "theta", "psi"]
    assert manifest["nx"] == 16 and manifest["substeps"] == 1
    F = ca.Function.load(str(tmp_path / "sphererobot_F.casadi"))
    robot = SphereRobot(RobotParams.paper(), "euler", substeps=1)
    x = robot.state_from_euler([0.1, 1.2, 0.3, 0, 0, 0.2, 0.4, 0.6, 0.8],
                               [0.5, -0.2, 0.1, 0, 0, 0, 0])
    p = np.array(json.loads((tmp_path / "manifest.json").read_text())["p_default"])
    np.testing.assert_allclose(np.array(F(x, [0.1, 0, 0, 0], 0.05, p)),
                               np.array(robot.F(x, [0.1, 0, 0, 0], 0.05)), rtol=0, atol=1e-14)
    # Another design through the same exported F: the parameters are an input.
    heavy = RobotParams.paper().replace(moving_mass=0.4)
    other = SphereRobot(heavy, "euler", substeps=1)
    np.testing.assert_allclose(
        np.array(F(x, [0.1, 0, 0, 0], 0.05, other.p_default)),
        np.array(other.F(x, [0.1, 0, 0, 0], 0.05)), rtol=0, atol=1e-14)
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize("argv, fragment", [
    (["--preset", "huge"], "unknown preset 'huge'"),
    (["--orientation", "matrix"], "allowed: quaternion, euler"),
    (["--substeps", "0"], "--substeps '0' must be >= 1"),
])
def test_export_cli__bad_value_gives_one_line_and_exit_2(tmp_path, argv, fragment):
    proc = subprocess.run([sys.executable, "-c", "from ocp.cli import main; main()", "export",
                           *argv, "--out", str(tmp_path / "o")], capture_output=True, text=True,
                          check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0], proc.stderr
    assert not (tmp_path / "o").exists()
