"""The compile cache is shared safely, verified before it is trusted, and loud when it falls back.

Each test uses a tiny SX Function (a compile takes well under a second) and its own cache in
``tmp_path``. Runs that stand for "another process" or "a later run" are real subprocesses of
this file (see ``_worker``), because a library loaded into this process cannot be unloaded.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import os
import signal
import stat
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from ocp import compile as cc

ROOT = Path(__file__).resolve().parents[2]
G = 9.81
X0 = [1.5, -2.0]


def model(g: float = G) -> ca.Function:
    """y = g x x0, whose constant g is stored as one double in the compiled library."""
    x = ca.SX.sym("x", 2)
    return ca.Function("f", [x], [g * x * x[0]], ["x"], ["y"])


def expected(g: float = G) -> np.ndarray:
    return g * np.array(X0) * X0[0]


def evaluate(fn: ca.Function) -> np.ndarray:
    return np.array(fn(x=X0)["y"]).ravel()


@pytest.fixture(autouse=True)
def isolated(tmp_path, monkeypatch):
    """A fresh cache, temp folder and counters for each test."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setenv("SPHEREROBOT_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("TMPDIR", str(tmp))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    monkeypatch.setattr(cc, "_private", {})
    for name in ("SPHEREROBOT_RETRY_COMPILE", "SPHEREROBOT_REQUIRE_COMPILED", "OCP_CACHE",
                 "OCP_RETRY_COMPILE", "OCP_REQUIRE_COMPILED", "CC"):
        monkeypatch.delenv(name, raising=False)
    cc.reset_compile_stats()
    return tmp_path


def warnings_of(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records
            if r.name == "ocp.compile" and r.levelno == logging.WARNING]


def script(path: Path, body: str) -> Path:
    path.write_text("#!/bin/sh\n" + body)
    path.chmod(0o755)
    return path


def run_worker(env: dict | None = None, **popen) -> subprocess.Popen:
    full = os.environ | {"PYTHONPATH": str(ROOT)} | (env or {})
    return subprocess.Popen([sys.executable, __file__], env=full, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **popen)


def worker_result(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    return json.loads(out.splitlines()[-1])


def the_library(folder: Path) -> Path:
    (lib,) = folder.glob("f_*.so")
    return lib


def test_two_processes__into_one_empty_cache__one_compiles_both_run_compiled(tmp_path):
    # A compiler that takes a second, so that the second process arrives during the build.
    slow = script(tmp_path / "slowcc", 'sleep 1\nexec gcc "$@"\n')
    procs = [run_worker({"CC": str(slow)}) for _ in range(2)]
    results = [worker_result(p) for p in procs]
    assert [r["class"] for r in results] == ["External", "External"]
    assert sum(r["stats"]["compiled"] for r in results) == 1
    assert sum(r["stats"]["loaded"] for r in results) == 1
    for r in results:
        np.testing.assert_allclose(r["y"], expected(), rtol=1e-12)
    cache = tmp_path / "cache"
    assert sorted(p.suffix for p in cache.iterdir()) == [".lock", ".sha256", ".so"]


def flip_constant(lib: Path) -> None:
    """The users' case: 9.81 became 9.31 among the library's constants."""
    data = lib.read_bytes()
    old, new = struct.pack("<d", G), struct.pack("<d", 9.31)
    assert data.count(old) == 1
    lib.write_bytes(data.replace(old, new))


def random_with_checksum(lib: Path) -> None:
    """Bytes that pass the checksum but are not a library: loading must fail, not crash."""
    junk = np.random.default_rng(0).bytes(lib.stat().st_size)
    lib.write_bytes(junk)
    lib.with_name(lib.name + ".sha256").write_text(
        f"{hashlib.sha256(junk).hexdigest()}  {lib.name}\n")


@pytest.mark.parametrize(("damage", "reason"), [
    (lambda lib: lib.write_bytes(lib.read_bytes()[:lib.stat().st_size // 2]), "SHA-256"),
    (lambda lib: lib.write_bytes(np.random.default_rng(1).bytes(lib.stat().st_size)),
     "SHA-256"),
    (flip_constant, "SHA-256"),
    (lambda lib: lib.with_name(lib.name + ".sha256").unlink(), "no checksum"),
    (random_with_checksum, "loading failed"),
], ids=["truncated", "random-bytes", "changed-constant", "no-manifest", "unloadable"])
def test_damaged_library__is_rebuilt_with_one_warning_and_gives_the_right_numbers(
        tmp_path, caplog, damage, reason):
    first = worker_result(run_worker())
    assert first["stats"]["compiled"] == 1
    lib = the_library(tmp_path / "cache")
    damage(lib)
    with caplog.at_level(logging.INFO, logger="ocp.compile"):
        fn = cc.compile_function(model())
    (warning,) = warnings_of(caplog)
    assert "damaged" in warning and "rebuilding" in warning and reason in warning
    assert str(lib) in warning
    assert fn.class_name() == "External"
    np.testing.assert_allclose(evaluate(fn), expected(), rtol=1e-12)
    assert cc.compile_stats() == {"compiled": 1, "loaded": 0, "fallback": 0, "rebuilt": 1}
    recorded = lib.with_name(lib.name + ".sha256").read_text().split()[0]
    assert hashlib.sha256(lib.read_bytes()).hexdigest() == recorded
    caplog.clear()
    cc.compile_function(model())
    assert warnings_of(caplog) == []
    assert cc.compile_stats()["loaded"] == 1


def test_cache_path_is_a_file__falls_back_to_a_private_cache_and_runs_compiled(
        tmp_path, caplog):
    blocked = tmp_path / "cache"
    blocked.write_text("not a folder")
    with caplog.at_level(logging.WARNING, logger="ocp.compile"):
        fn = cc.compile_function(model(2.0))
        again = cc.compile_function(model(2.0))
    (warning,) = warnings_of(caplog)
    assert str(blocked) in warning and "not writable (it is a file)" in warning
    assert fn.class_name() == again.class_name() == "External"
    np.testing.assert_allclose(evaluate(fn), expected(2.0), rtol=1e-12)
    assert cc.compile_stats()["compiled"] == 1 and cc.compile_stats()["loaded"] == 1
    (private,) = (tmp_path / "tmp").glob("ocp-cache~*")
    assert len(list(private.glob("f_*.so"))) == 1
    assert blocked.read_text() == "not a folder"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder anyway")
def test_read_only_cache__falls_back_to_a_private_cache(tmp_path, caplog):
    folder = tmp_path / "cache"
    folder.mkdir()
    folder.chmod(stat.S_IRUSR | stat.S_IXUSR)
    try:
        with caplog.at_level(logging.WARNING, logger="ocp.compile"):
            fn = cc.compile_function(model(3.0))
    finally:
        folder.chmod(0o700)
    (warning,) = warnings_of(caplog)
    assert str(folder) in warning and "not writable" in warning
    assert fn.class_name() == "External"
    assert list(folder.iterdir()) == []


def failing_compiler(tmp_path: Path) -> tuple[Path, Path]:
    """A compiler that prints an error and exits 1; it logs each compile to a file."""
    runs = tmp_path / "runs.log"
    return script(tmp_path / "badcc", f"""case "$1" in --version) echo "badcc 1.0"; exit 0;; esac
echo "$@" >> "{runs}"
echo "badcc: error: out of frobnication licences" >&2
echo "second line of detail" >&2
exit 1
"""), runs


def compiles(runs: Path) -> int:
    return len(runs.read_text().splitlines()) if runs.exists() else 0


def test_failing_compiler__warns_with_its_error_runs_interpreted_and_is_not_retried(
        tmp_path, monkeypatch, caplog):
    bad, runs = failing_compiler(tmp_path)
    monkeypatch.setenv("CC", str(bad))
    fn = model(4.0)
    with caplog.at_level(logging.WARNING, logger="ocp.compile"):
        first = cc.compile_function(fn)
    (warning,) = warnings_of(caplog)
    assert "out of frobnication licences" in warning and "interpreted (slower)" in warning
    assert first.class_name() == "SXFunction"
    np.testing.assert_allclose(evaluate(first), expected(4.0), rtol=1e-12)
    assert compiles(runs) == 1
    (marker,) = (tmp_path / "cache").glob("f_*.failed")
    assert "out of frobnication licences" in marker.read_text()

    # A later run (fresh warnings) uses the record: one warning, no compiler run.
    cc.reset_compile_stats()
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="ocp.compile"):
        again = cc.compile_function(fn)
        cc.compile_function(fn)
    (warning,) = warnings_of(caplog)
    assert "earlier run" in warning and "out of frobnication licences" in warning
    assert compiles(runs) == 1
    assert cc.compile_stats()["fallback"] == 2
    np.testing.assert_allclose(evaluate(again), expected(4.0), rtol=1e-12)

    cc.compile_function(fn, flags=("-O0",))  # new flags, new key: tried
    assert compiles(runs) == 2
    monkeypatch.setenv("SPHEREROBOT_RETRY_COMPILE", "1")
    cc.compile_function(fn)
    assert compiles(runs) == 3


def test_require__raises_compile_error_instead_of_falling_back(tmp_path, monkeypatch):
    bad, _ = failing_compiler(tmp_path)
    monkeypatch.setenv("CC", str(bad))
    with pytest.raises(cc.CompileError, match="out of frobnication licences"):
        cc.compile_function(model(5.0), require=True)
    monkeypatch.setenv("SPHEREROBOT_REQUIRE_COMPILED", "1")
    with pytest.raises(cc.CompileError, match="earlier run.*out of frobnication licences"):
        cc.compile_function(model(5.0))
    assert cc.compile_stats()["fallback"] == 0
    assert issubclass(cc.CompileError, RuntimeError)


def test_no_compiler__warns_once_and_require_raises(tmp_path, monkeypatch, caplog):
    empty = tmp_path / "bin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    monkeypatch.setenv("CC", "no-such-cc")
    with caplog.at_level(logging.WARNING, logger="ocp.compile"):
        fn = cc.compile_function(model(6.0))
        cc.compile_function(model(6.0))
    (warning,) = warnings_of(caplog)
    assert "no C compiler" in warning and "interpreted" in warning
    np.testing.assert_allclose(evaluate(fn), expected(6.0), rtol=1e-12)
    with pytest.raises(cc.CompileError, match="no C compiler"):
        cc.compile_function(model(6.0), require=True)


def test_killed_build__leftovers_are_cleaned_by_the_next_build(tmp_path):
    ready = tmp_path / "compiled"
    # The compiler finishes the partial library, then hangs until the run is killed.
    hang = script(tmp_path / "hangcc", 'case "$1" in --version) exec gcc "$@";; esac\n'
                  f'gcc "$@"\ntouch "{ready}"\nsleep 60\n')
    proc = run_worker({"CC": str(hang)}, start_new_session=True)
    deadline = time.monotonic() + 60
    while not ready.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert ready.exists(), proc.communicate()[1]
    os.killpg(proc.pid, signal.SIGTERM)
    proc.communicate(timeout=30)
    cache, tmp = tmp_path / "cache", tmp_path / "tmp"
    (partial,) = cache.glob("*.tmp")
    (build,) = tmp.glob("ocp-build~*")
    assert list(cache.glob("*.c")) == []  # the C source never enters the cache
    # Someone else's build still running (kept), and an old file of a reused pid (removed).
    running = cache / f"g_x.so~{cc._HOST}~{os.getpid()}~0000.tmp"
    running.write_bytes(b"partial")
    ancient = cache / f"h_x.so~{cc._HOST}~{os.getpid()}~0001.tmp"
    ancient.write_bytes(b"partial")
    old = time.time() - 2 * cc.STALE_AFTER
    os.utime(ancient, (old, old))

    fn = cc.compile_function(model(7.0))
    assert fn.class_name() == "External"
    assert not partial.exists() and not build.exists() and not ancient.exists()
    assert running.exists()


def test_flags__are_part_of_the_key_and_compiles_are_announced(tmp_path, caplog):
    with caplog.at_level(logging.INFO, logger="ocp.compile"):
        cc.compile_function(model(8.0), flags=("-O1",))
        cc.compile_function(model(8.0), flags=("-O0",))
        cc.compile_function(model(8.0), flags=("-O0",))
    assert len(list((tmp_path / "cache").glob("f_*.so"))) == 2
    assert cc.compile_stats() == {"compiled": 2, "loaded": 1, "fallback": 0, "rebuilt": 0}
    messages = [r.getMessage() for r in caplog.records if r.name == "ocp.compile"]
    announced = [m for m in messages if m.startswith("compiling f: ")]
    assert len(announced) == 2 and f"cached in {tmp_path / 'cache'}" in announced[0]
    assert re.search(r"\d+ kB of C in 1 unit\(s\), about \d+ s \(once", announced[0])
    assert sum(m.startswith("compiled f in ") for m in messages) == 2
    # Each compile is announced before it runs.
    assert messages.index(announced[0]) < next(i for i, m in enumerate(messages)
                                               if m.startswith("compiled f in "))
    assert warnings_of(caplog) == []


def test_cache_dir__is_named_after_the_app_unless_set_by_the_environment(
        tmp_path, monkeypatch):
    monkeypatch.delenv("SPHEREROBOT_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setattr(cc, "_app", "ocp")
    assert cc.cache_dir() == tmp_path / "ocp"
    cc.set_cache_app("sphererobot")
    assert cc.cache_dir() == tmp_path / "sphererobot"
    monkeypatch.setenv("OCP_CACHE", str(tmp_path / "o"))
    assert cc.cache_dir() == tmp_path / "o"
    monkeypatch.setenv("SPHEREROBOT_CACHE", str(tmp_path / "s"))
    assert cc.cache_dir() == tmp_path / "s"
    for bad in ("", "a/b", ".."):
        with pytest.raises(ValueError, match="cache app name"):
            cc.set_cache_app(bad)
    with pytest.raises(ValueError, match="flags must be a tuple of str"):
        cc.compile_function(model(), flags="-O1")


def _worker() -> None:
    """One run: compile the model, print what happened as JSON."""
    fn = cc.compile_function(model())
    print(json.dumps({"class": fn.class_name(), "stats": cc.compile_stats(),
                      "y": evaluate(fn).tolist()}))


if __name__ == "__main__":
    _worker()


def _stage(g: float) -> ca.Function:
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    return ca.Function("stage", [x, u], [g * x * u, ca.sin(x[0]) + u], ["x", "u"], ["y", "z"])


def test_kernel__compiles_once_and_another_horizon_or_substep_count_links_an_interface(
        tmp_path):
    """The RK4 kernel of :mod:`ocp.rk4` is made of units that depend on the model only: a
    second stage count, and a second sub-step count, each compile one small interface unit
    and link it with the kernel's cached objects."""
    from ocp.integrators import make_step, mapped_linearisation

    x, u, th = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("th")
    f = ca.Function("f", [x, u, th], [ca.vertcat(x[1], -th * ca.sin(x[0]) + u)])
    rng = np.random.default_rng(0)
    objects = []
    for n, substeps in ((3, 2), (6, 2), (6, 3)):
        ext = mapped_linearisation(f, 2, 1, substeps, n)
        assert ext is not None and ext.is_a("External")
        X, U, P = rng.normal(size=(2, n)), rng.normal(size=(1, n)), np.full((1, n), 0.1)
        step = make_step(f, 2, 1, "rk4", substeps).expand()
        want = np.hstack([np.array(step(X[:, k], U[:, k], 0.1, 0.8)[0]) for k in range(n)])
        np.testing.assert_allclose(np.array(ext(X, U, P, 0.8)[0]), want, rtol=0, atol=1e-14)
        objects.append(set(p.name for p in (tmp_path / "cache").glob("part_*.o")))
    assert objects[0] < objects[1] < objects[2]
    assert len(objects[1] - objects[0]) == 1 and len(objects[2] - objects[1]) == 1
    assert cc.compile_stats()["compiled"] == 3


def test_alias__finds_the_library_without_its_source_and_refuses_a_damaged_one(tmp_path):
    fn = model(2.5)
    ext = cc.compile_function(fn, alias="made-from-2.5")
    found = cc.load_alias("f", "made-from-2.5")
    assert found is not None and np.allclose(evaluate(found), expected(2.5))
    assert cc.load_alias("f", "made-from-something-else") is None
    assert cc.load_alias("f", "made-from-2.5", flags=("-O2",)) is None  # other flags
    lib = next((tmp_path / "cache").glob("f_*.so"))
    with open(lib, "ab") as handle:  # appended bytes: the checksum no longer matches
        handle.write(b"\0")
    assert cc.load_alias("f", "made-from-2.5") is None
    assert np.allclose(evaluate(ext), expected(2.5))


def test_stored_function__is_built_once_then_loaded_and_rebuilt_when_damaged(tmp_path):
    x = ca.SX.sym("x", 3)
    expr = ca.sin(x) * x[0]
    builds = []

    def build():
        builds.append(1)
        return ca.Function("d_e", [x], [ca.jacobian(expr, x)])

    key = ca.Function("e", [x], [expr]).serialize()
    first = cc.stored_function("d_e", key, build)
    again = cc.stored_function("d_e", key, build)
    assert len(builds) == 1
    point = [0.3, -1.2, 2.0]
    np.testing.assert_array_equal(np.array(again(point)), np.array(first(point)))
    other = cc.stored_function("d_e", key + " ", build)  # another key: built anew
    assert len(builds) == 2 and np.allclose(np.array(other(point)), np.array(first(point)))
    for path in (tmp_path / "cache").glob("d_e_*.casadi"):
        path.write_text(path.read_text()[:-10])  # cut short: the checksum no longer matches
    rebuilt = cc.stored_function("d_e", key, build)
    assert len(builds) == 3
    np.testing.assert_array_equal(np.array(rebuilt(point)), np.array(first(point)))


def test_lock_held_by_a_stopped_compile__is_taken_over_with_one_line(
        tmp_path, monkeypatch, caplog):
    """Ctrl-Z during a cold compile: the stopped process keeps its lock, and the next run
    compiles beside it instead of waiting for ever."""
    started = tmp_path / "started"
    # The first compile (the other process's) hangs; the ones after it run at once.
    slow = script(tmp_path / "slowcc", 'case "$1" in --version) exec gcc "$@";; esac\n'
                  f'if [ ! -e "{started}" ]; then touch "{started}"; sleep 30; fi\n'
                  'exec gcc "$@"\n')
    monkeypatch.setenv("CC", str(slow))
    proc = run_worker({"CC": str(slow)}, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while not started.exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert started.exists(), proc.communicate()[1]
        os.killpg(proc.pid, signal.SIGSTOP)
        (lock,) = (tmp_path / "cache").glob("f_*.lock")
        assert lock.read_text().split() == [cc._HOST, str(proc.pid)]  # the holder says who
        with caplog.at_level(logging.INFO, logger="ocp.compile"):
            fn = cc.compile_function(model())
        assert fn.class_name() == "External"
        np.testing.assert_allclose(evaluate(fn), expected(), rtol=1e-12)
        (line,) = [m for m in warnings_of(caplog) if "stopped" in m]
        assert f"pid {proc.pid}" in line and "compiling it here too" in line
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=30)


def test_transient_compile_failure__is_not_recorded_and_the_next_run_compiles(
        tmp_path, monkeypatch, caplog):
    """A full disk while compiling: the function runs interpreted this time, the failure is
    not made permanent, and once there is room again the next run compiles."""
    full = script(tmp_path / "fullcc", 'case "$1" in --version) exec gcc "$@";; esac\n'
                  'echo "fatal error: error writing to /tmp/ccX.s: No space left on device" >&2\n'
                  'exit 1\n')
    monkeypatch.setenv("CC", str(full))
    with caplog.at_level(logging.WARNING, logger="ocp.compile"):
        first = cc.compile_function(model(3.0))
    assert first.class_name() == "SXFunction"
    (warning,) = warnings_of(caplog)
    assert "No space left on device" in warning and "next run tries again" in warning
    assert list((tmp_path / "cache").glob("*.failed")) == []
    # A record of a transient failure left by an older version is not trusted either.
    (tmp_path / "cache" / "f_0000.failed").write_text("No space left on device\n")
    monkeypatch.delenv("CC")
    cc.reset_compile_stats()
    again = cc.compile_function(model(3.0))
    assert again.class_name() == "External" and cc.compile_stats()["compiled"] == 1
    np.testing.assert_allclose(evaluate(again), expected(3.0), rtol=1e-12)


def test_fallback__names_every_function_it_affects(tmp_path, monkeypatch, caplog):
    empty = tmp_path / "bin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    monkeypatch.setenv("CC", "no-such-cc")
    x = ca.SX.sym("x")
    fns = [ca.Function(name, [x], [ca.sin(x) * k]) for k, name in enumerate("abc", 1)]
    with caplog.at_level(logging.WARNING, logger="ocp.compile"):
        for fn in fns + fns:
            cc.compile_function(fn)
    warnings = warnings_of(caplog)
    assert len(warnings) == 3  # one line per function, not per call, not one for all
    for fn, line in zip(fns, warnings, strict=True):
        assert f"{fn.name()} runs interpreted" in line and "no C compiler" in line
