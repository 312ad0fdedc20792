"""Every result file is written atomically: a write that fails (a full disk) leaves the old
file or none, never a truncated one, and no temporary files.

The failing writes are real: a process whose file-size limit (``RLIMIT_FSIZE``) is smaller
than the file gets ``EFBIG`` from the kernel, as a full disk gives ``ENOSPC``; and, where the
machine allows mounting one, a 64 kB tmpfs really fills up.
"""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import textwrap
import uuid
from pathlib import Path

import numpy as np
import pytest

from ocp.result import OcpResult
from sphererobot.io import atomic_path, write_json

LIMIT = 20_000  # bytes: a plan.json of 40 intervals is about 60 kB


def _limited():
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of being killed
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, LIMIT))


def _run_limited(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, preexec_fn=_limited, timeout=300, check=False)


def test_write_json__too_big_for_the_disk_keeps_the_old_file_and_no_temporaries(tmp_path):
    target = tmp_path / "plan.json"
    write_json(target, {"old": True})
    proc = _run_limited(f"""
        import numpy as np
        from sphererobot.io import write_json
        try:
            write_json({str(target)!r}, {{"x": np.zeros((100, 40))}})
        except OSError as exc:
            print("OSError", exc.errno)
    """)
    assert "OSError 27" in proc.stdout, proc.stderr  # EFBIG
    assert json.loads(target.read_text()) == {"old": True}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.json"]


def test_ocp_result_and_simulation_save__fail_whole(tmp_path):
    proc = _run_limited(f"""
        import numpy as np
        from sphererobot import RobotParams, SphereRobot, simulate
        robot = SphereRobot(RobotParams.paper(), "quaternion")
        x0 = robot.state_from_euler([0, 1.5, 0, 0, 0, .5, .5, .5, .5], [0, 1, 0, 0, 0, 0, 0])
        res = simulate(robot, x0, "hold", np.linspace(0, 2, 201))
        for name in ("trajectory.csv", "trajectory.npz"):
            try:
                res.save({str(tmp_path)!r} + "/" + name)
            except OSError as exc:
                print(name, "OSError", exc.errno)
    """)
    assert "trajectory.csv OSError 27" in proc.stdout, proc.stderr
    assert "trajectory.npz OSError 27" in proc.stdout, proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_plan_cli__a_full_disk_exits_1_with_one_line_and_no_truncated_plan_json(tmp_path):
    # The limit is set once the plan is solved, just before its files are written: set at
    # the start it would also fail compiling the model, and record that in the shared cache.
    out = tmp_path / "p"
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(f"""
        import resource, signal
        import ocp.rolling.runs as runs
        save_plan = runs.save_plan

        def limited(*args, **kwargs):
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            resource.setrlimit(resource.RLIMIT_FSIZE, ({LIMIT}, {LIMIT}))
            return save_plan(*args, **kwargs)

        runs.save_plan = limited
        from ocp.cli import main
        main(["plan", "--to", "1,0", "--out", {str(out)!r}])
    """)], capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 1, proc.stderr
    # A cold compile cache adds its two "compiling ... / compiled ..." lines; nothing else.
    lines = [ln for ln in proc.stderr.strip().splitlines() if not ln.startswith("compil")]
    assert lines == [f"error: {out / 'plan.json'}: File too large"], proc.stderr
    assert list(out.iterdir()) == []  # no truncated plan.json, no temporaries


def test_atomic_path__an_exception_leaves_the_old_content(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("the writer failed")
    assert target.read_text() == "old" and sorted(tmp_path.iterdir()) == [target]


@pytest.fixture
def tiny_tmpfs(tmp_path):
    mnt = tmp_path / f"tmpfs-{uuid.uuid4().hex[:6]}"
    mnt.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)],
                          capture_output=True, check=False)
    if proc.returncode != 0 or not os.path.ismount(mnt):
        pytest.skip("mounting a tmpfs is not allowed here")
    yield mnt
    subprocess.run(["umount", str(mnt)], check=False)


def test_ocp_result_save__on_a_full_tmpfs_raises_and_leaves_no_partial_file(tiny_tmpfs: Path):
    n = 4000
    result = OcpResult(t=np.linspace(0, 1, n + 1), x=np.zeros((n + 1, 2)), u=np.zeros((n, 1)),
                       state_names=("p", "v"), control_names=("a",), cost=0.0, success=True,
                       status="ok", iterations=1, solve_time_s=0.0, w=np.zeros(10),
                       lam_x=np.zeros(10), lam_g=np.zeros(3))
    with pytest.raises(OSError):
        result.save(tiny_tmpfs / "plan.json")  # about 200 kB of JSON on 64 kB
    assert list(tiny_tmpfs.iterdir()) == []


@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002])
def test_atomic_writes__give_the_files_the_mode_the_umask_says(tmp_path, mask):
    """Results are for colleagues too: a file written atomically gets the mode any new file
    gets under the umask (not the temporary file's private 0600)."""
    import ocp.io

    from sphererobot.io import write_json

    old = os.umask(mask)
    try:
        files = [write_json(tmp_path / "a.json", {"x": 1}),
                 ocp.io.write_text(tmp_path / "b.txt", "text")]
        plain = tmp_path / "plain"
        plain.write_text("x")
    finally:
        os.umask(old)
    for f in files:
        assert f.stat().st_mode & 0o777 == 0o666 & ~mask == plain.stat().st_mode & 0o777, f
