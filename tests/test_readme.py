"""The README's snippets run: its Python blocks, its first command's job and its benchmarks."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"```(\w+)\n(.*?)```", README, flags=re.S)
PYTHON = [code for lang, code in BLOCKS if lang == "python"]
BASH = [code for lang, code in BLOCKS if lang == "bash"]


def test_readme__opens_with_the_install_and_test_commands():
    assert BASH[0].strip() == "pip install . && sphererobot demo --out demo"
    assert BASH[1].strip() == 'pip install ".[test]" && python -m pytest -q -n auto'
    assert README.index(BASH[0]) < README.index("## ")


@pytest.mark.parametrize("code", PYTHON, ids=[f"python-{i}" for i in range(len(PYTHON))])
def test_readme__python_snippet_runs(code, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {"__name__": "__readme__"})
    printed = capsys.readouterr().out
    assert printed.strip(), "each snippet prints its result"


def test_readme__main_job_plans_and_tracks_and_writes_its_plots(tmp_path):
    proc = subprocess.run([sys.executable, "-c", "from ocp.cli import main; main()", "demo",
                           "--out", str(tmp_path / "demo")], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    plan = json.loads((tmp_path / "demo/plan/plan.json").read_text())
    assert plan["success"] and plan["verify"]["miss_to_target_m"] < 1e-2
    mpc = json.loads((tmp_path / "demo/mpc/mpc.json").read_text())
    assert mpc["solver_failures"] == 0 and mpc["rms_tracking_error_m"] < 0.05
    for name in ("plan/plan.png", "mpc/mpc.png", "mpc/path.png", "mpc/error.png",
                 "mpc/torques.png", "mpc/masses.png", "mpc/step_time.png"):
        assert (tmp_path / "demo" / name).stat().st_size > 10_000, name


def test_readme__benchmark_commands_name_existing_scripts():
    bench = BASH[2]
    scripts = re.findall(r"python (benchmarks/\w+\.py)", bench)
    assert scripts == ["benchmarks/dynamics.py", "benchmarks/plan.py", "benchmarks/mpc.py"]
    for s in scripts:
        assert (ROOT / s).is_file(), s


def test_readme__dynamics_benchmark_prints_its_figures():
    # Few evaluations per timing sample: the test checks the counts, not the times.
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/dynamics.py"), "--repeat", "20"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    rows = [line.split() for line in proc.stdout.splitlines() if line.startswith(("euler",
                                                                                 "quaternion"))]
    assert len(rows) == 4
    # f stays small enough for optimisation with exact derivatives (issue: no 100 ms Hessians).
    assert all(int(r[2]) < 2000 for r in rows if r[1] == "f")
    assert "Figure 4 simulation" in proc.stdout
    chain = [int(line.split(": ")[1].split()[0]) for line in proc.stdout.splitlines()
             if line.startswith("chain-rule Jacobian")]
    ad = [int(r[4]) for r in rows if r[1] == "F"]
    assert len(chain) == 2 and all(c < a for c, a in zip(chain, ad))


def test_readme__plan_and_mpc_benchmarks_print_their_tables():
    plan = subprocess.run([sys.executable, str(ROOT / "benchmarks/plan.py"), "--fast",
                           "--repeats", "1"], capture_output=True, text=True, timeout=900)
    assert plan.returncode == 0, plan.stderr
    row = next(line.split() for line in plan.stdout.splitlines() if line.startswith("ipopt "))
    assert row[-1] == "Solve_Succeeded"
    assert float(row[-2]) < 1e-2  # replay miss to the plan [m]
    mpc = subprocess.run([sys.executable, str(ROOT / "benchmarks/mpc.py"), "--duration", "2",
                          "--no-do-mpc"], capture_output=True, text=True, timeout=900)
    assert mpc.returncode == 0, mpc.stderr
    assert "rti nominal" in mpc.stdout and "goals (issue 5)" in mpc.stdout
