"""Export of the dynamics as C code (CasADi code generation) and serialized CasADi Functions.

The exported Functions take and give dense, column-major arrays only, so a C caller needs no
sparsity bookkeeping:

- ``sphererobot_f``: ``(x, tau, p) -> xdot``, :attr:`SphereRobot.f`;
- ``sphererobot_F``: ``(x0, tau, dt, p) -> xf``, :attr:`SphereRobot.F` (RK4, torques held);
- ``sphererobot_jac_f``: ``(x, tau, p) -> (jac_xdot_x, jac_xdot_tau)``;
- ``sphererobot_jac_F``: ``(x0, tau, dt, p) -> (jac_xf_x0, jac_xf_tau, jac_xf_dt)``.

``p`` is the parameter vector (``manifest.json`` names its entries and gives the preset's
values), so one exported library serves every design. The Jacobians are by the other inputs.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca

from .model import Orientation, SphereRobot
from .params import RobotParams

__all__ = ["C_FILE", "EXPORTABLE", "ExportResult", "export", "exported_functions"]

log = logging.getLogger(__name__)

#: Name of the generated C source; the header has the same stem and ``.h``.
C_FILE = "sphererobot.c"
_PREFIX = "sphererobot_"
#: The Functions :func:`export` can write, by their short names.
EXPORTABLE: tuple[str, ...] = ("f", "F", "jac_f", "jac_F")


@dataclass(frozen=True, kw_only=True)
class ExportResult:
    """What :func:`export` wrote.

    Attributes
    ----------
    out_dir : the folder.
    functions : the exported Functions by name (``sphererobot_f``, ...).
    files : names of the files written in ``out_dir``.
    manifest : the contents of ``manifest.json``.
    """

    out_dir: Path
    functions: dict[str, ca.Function] = field(default_factory=dict)
    files: tuple[str, ...] = ()
    manifest: dict = field(default_factory=dict)


def exported_functions(robot: SphereRobot,
                       names: tuple[str, ...] = EXPORTABLE) -> dict[str, ca.Function]:
    """The exported Functions of ``robot`` (``names`` of :data:`EXPORTABLE`), dense, by name.

    Each is built from fresh SX inputs named as the original's (``x, tau, p`` and ``x0, tau,
    dt, p``); the Jacobians are those of :attr:`SphereRobot.f` and :attr:`SphereRobot.F` by
    every input but ``p``, named ``jac_<output>_<input>`` as ``Function.jacobian`` names them.
    """
    unknown = [n for n in names if n not in EXPORTABLE]
    if unknown or not names:
        raise ValueError(f"functions {list(unknown) or 'none'} cannot be exported; allowed: "
                         f"{', '.join(EXPORTABLE)}")
    out: dict[str, ca.Function] = {}
    for short, fn in (("f", robot.f), ("F", robot.F)):
        args = [ca.SX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(fn.n_in())]
        (res,) = fn.call(args)
        name_out = fn.name_out(0)
        if short in names:
            out[_PREFIX + short] = ca.Function(_PREFIX + short, args, [ca.densify(res)],
                                               fn.name_in(), [name_out])
        if "jac_" + short in names:
            jacs = [ca.densify(ca.jacobian(res, a)) for a in args[:-1]]
            out[_PREFIX + "jac_" + short] = ca.Function(
                _PREFIX + "jac_" + short, args, jacs, fn.name_in(),
                [f"jac_{name_out}_{fn.name_in(i)}" for i in range(fn.n_in() - 1)])
    return out


def _signature(fn: ca.Function) -> dict:
    return {
        "inputs": [{"name": fn.name_in(i), "shape": list(fn.size_in(i))}
                   for i in range(fn.n_in())],
        "outputs": [{"name": fn.name_out(i), "shape": list(fn.size_out(i))}
                    for i in range(fn.n_out())],
        "work": dict(zip(("sz_arg", "sz_res", "sz_iw", "sz_w"),
                         (fn.sz_arg(), fn.sz_res(), fn.sz_iw(), fn.sz_w()))),
        "file": f"{fn.name()}.casadi",
    }


def _readme(robot: SphereRobot, functions: dict[str, ca.Function], preset: str) -> str:
    header = C_FILE.replace(".c", ".h")
    lines = [
        "sphererobot: exported dynamics",
        "==============================",
        "",
        (f"Spherical robot with four cable-driven masses, {preset!r} preset, "
         f"{robot.orientation} state form, F = {robot.substeps} RK4 sub-steps."),
        "Parameters and sizes are in manifest.json. Units: SI (m, s, rad, kg, N m).",
        "",
        f"State x ({robot.nx}): " + ", ".join(robot.state_names),
        f"Control tau ({robot.nu}), motor torques [N m]: " + ", ".join(robot.control_names),
        "dt: the step length of F [s] (scalar).",
        f"p ({robot.np}), the parameters: " + ", ".join(robot.param_names)
        + " (slope and heading in rad); the preset's values are in manifest.json (p_default).",
        "",
        "Functions (all inputs and outputs dense; matrices column-major):",
    ]
    for name, fn in functions.items():
        ins = ", ".join(f"{fn.name_in(i)}[{fn.nnz_in(i)}]" for i in range(fn.n_in()))
        outs = ", ".join(
            f"{fn.name_out(i)}[{fn.size1_out(i)}x{fn.size2_out(i)}]" for i in range(fn.n_out()))
        lines.append(f"  {name}: ({ins}) -> ({outs})")
    lines += [
        "",
        "Files:",
        f"  {C_FILE}, {header}  C source and header (CasADi code generation, C99).",
        "  <name>.casadi       serialized Functions: casadi.Function.load('<name>.casadi').",
        "  manifest.json       names, sizes, work sizes, state/control names, parameters.",
        "",
        "C API (one set per function NAME, declared in the header):",
        "  int NAME(const casadi_real** arg, casadi_real** res, casadi_int* iw,",
        "           casadi_real* w, int mem);   /* returns 0 on success */",
        "  int NAME_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw,",
        "                casadi_int* sz_w);      /* sizes of arg, res, iw, w */",
        "  casadi_int NAME_n_in(void); casadi_int NAME_n_out(void);",
        "  int NAME_checkout(void); void NAME_release(int mem);",
        "arg[i] points to input i, res[j] to output j (NULL to skip it); casadi_real is double.",
        "",
        "Example:",
        f'  #include "{header}"',
        "  casadi_int n_arg, n_res, n_iw, n_w;",
        "  sphererobot_f_work(&n_arg, &n_res, &n_iw, &n_w);",
        "  /* allocate arg[n_arg], res[n_res], iw[n_iw], w[n_w] */",
        "  arg[0] = x; arg[1] = tau; arg[2] = p; res[0] = xdot;",
        "  int mem = sphererobot_f_checkout();",
        "  sphererobot_f(arg, res, iw, w, mem);",
        "  sphererobot_f_release(mem);",
        "",
        f"Build: gcc -O2 -c {C_FILE}   (link with -lm; with jac_F, minutes: its C is most of",
        "the file; -O1 or export --functions f,F,jac_f to leave it out)",
        "",
    ]
    return "\n".join(lines)


def export(out_dir: str | Path, *, preset: str = "paper", orientation: Orientation = "quaternion",
           substeps: int = 2, functions: tuple[str, ...] = EXPORTABLE) -> ExportResult:
    """Write the robot's ``f``, ``F`` and their Jacobians as C code and ``.casadi`` files.

    Parameters
    ----------
    out_dir : folder to write to (made if missing).
    preset : ``"paper"`` or ``"prototype"`` (:meth:`RobotParams.preset`).
    orientation : ``"quaternion"`` (state (17)) or ``"euler"`` (state (16)).
    substeps : RK4 sub-steps of the discrete step ``F``.
    functions : which of :data:`EXPORTABLE` to write. ``jac_F`` makes most of the code: on
        the quaternion form with 2 sub-steps, ``f`` is 19 kB of C and compiles with
        ``gcc -O2`` in 0.2 s, ``F`` 135 kB in 1.3 s, ``jac_f`` 121 kB in 1.4 s, ``jac_F``
        3.9 MB in about 270 s (measured on a shared 2-core machine).

    Returns
    -------
    ExportResult
        The Functions exported and the files written: ``sphererobot.c``, ``sphererobot.h``,
        one ``<name>.casadi`` per Function, ``README.txt`` and ``manifest.json``.
    """
    params = RobotParams.preset(preset)
    robot = SphereRobot(params, orientation, substeps=substeps)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    selected = functions
    functions = exported_functions(robot, tuple(selected))

    gen = ca.CodeGenerator(C_FILE, {"with_header": True})
    for fn in functions.values():
        gen.add(fn)
    gen.generate(str(out) + "/")
    files = [C_FILE, C_FILE.replace(".c", ".h")]
    for name, fn in functions.items():
        fn.save(str(out / f"{name}.casadi"))
        files.append(f"{name}.casadi")

    manifest = {
        "functions": {name: _signature(fn) for name, fn in functions.items()},
        "nx": robot.nx, "nu": robot.nu, "state_names": list(robot.state_names),
        "control_names": list(robot.control_names), "orientation": robot.orientation,
        "substeps": robot.substeps, "preset": preset, "params": params.to_dict(),
        "param_names": list(robot.param_names), "p_default": robot.p_default.tolist(),
        "c_source": C_FILE, "c_header": C_FILE.replace(".c", ".h"),
        "casadi_version": ca.__version__,
    }
    (out / "README.txt").write_text(_readme(robot, functions, preset))
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1))
    files += ["README.txt", "manifest.json"]
    log.info("exported %s to %s", ", ".join(functions), out)
    return ExportResult(out_dir=out, functions=functions, files=tuple(files), manifest=manifest)
