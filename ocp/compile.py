"""Compile CasADi Functions to C once and keep the shared library for later runs.

Interpreted SX is about ten times slower than compiled C on the stage derivatives that
dominate each solver iteration (PERFORMANCE.md item 2), while compiling takes seconds. So the
code generated for a Function and its Jacobian is compiled once with the system's C compiler
and cached under a key of the generated source: a second run with the same model starts at
once. Without a compiler the interpreted Function is used and a warning is logged.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

__all__ = ["cache_dir", "compile_function"]

log = logging.getLogger(__name__)

#: Optimisation flags. -O1 compiles a 140 k-instruction Jacobian in about 9 s and runs it
#: 11x faster than the SX virtual machine; -O3 ran 15 % faster but took 140 s to compile.
DEFAULT_FLAGS = ("-O1",)


def cache_dir() -> Path:
    """Folder of the compiled libraries: ``$SPHEREROBOT_CACHE`` or ``~/.cache/sphererobot``."""
    env = os.environ.get("SPHEREROBOT_CACHE")
    base = Path(env) if env else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return base if env else base / "sphererobot"


def _compiler() -> str | None:
    for cc in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if cc and shutil.which(cc):
            return cc
    return None


def compile_function(fn: ca.Function, *, jacobian: bool | ca.Function = True,
                     flags: tuple[str, ...] = DEFAULT_FLAGS) -> ca.Function:
    """A compiled copy of ``fn`` (and of its Jacobian, which CasADi then uses for AD).

    Parameters
    ----------
    fn : casadi.Function
        An SX Function (or an MX one that generates self-contained C).
    jacobian : bool or casadi.Function
        Also compile ``fn.jacobian()`` (or the given Function, laid out and named like it)
        into the same library, so derivatives of calls to the compiled Function are compiled
        too.
    flags : tuple of str
        C compiler flags.

    Returns
    -------
    casadi.Function
        ``casadi.external`` of the cached library, with ``fn``'s name, inputs and outputs; or
        ``fn`` itself when no C compiler is available or compilation fails.
    """
    cc = _compiler()
    if cc is None:
        log.warning("no C compiler found; %s runs interpreted (slower)", fn.name())
        return fn
    name = fn.name()
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        gen.add(fn)
        if isinstance(jacobian, ca.Function):
            gen.add(jacobian)
        elif jacobian:
            gen.add(fn.jacobian())
        gen.generate(tmp + os.sep)
        source = Path(tmp, f"{name}.c").read_text()
    key = hashlib.sha256((source + cc + " ".join(flags) + ca.__version__).encode()).hexdigest()
    folder = cache_dir()
    lib = folder / f"{name}_{key[:20]}.so"
    if not lib.exists():
        folder.mkdir(parents=True, exist_ok=True)
        src = folder / f"{name}_{key[:20]}.c"
        src.write_text(source)
        partial = lib.with_suffix(f".{os.getpid()}.tmp")
        log.info("compiling %s (%d kB of C) into %s", name, len(source) // 1000, lib)
        try:
            subprocess.run([cc, "-shared", "-fPIC", *flags, str(src), "-o", str(partial)],
                           check=True, capture_output=True, text=True)
        except (subprocess.CalledProcessError, OSError) as exc:
            log.warning("compiling %s failed (%s); running it interpreted", name, exc)
            return fn
        finally:
            src.unlink(missing_ok=True)
        partial.replace(lib)  # atomic: a concurrent run sees the whole library or none
    return ca.external(name, str(lib))
