"""C for an SX Function evaluated on several stages at once, in GCC vector types.

CasADi writes one scalar C statement per SX instruction. A model's right-hand side and its
Jacobian are the same instructions at each of the N stages, so the same statements on
``double`` vectors of ``LANES`` stages (``__attribute__((vector_size))``, GCC and clang) do
four stages for about the price of one. Only the operations the model parts use are
translated; another one raises ValueError, and the caller falls back to CasADi's scalar code.

:func:`simd_units` writes the vector function in translation units compiled side by side;
:mod:`ocp.rk4` builds the RK4 kernel on it (the planner's step and NLP Jacobian, and the
condensed real-time iteration of :mod:`ocp.rti_c`).
"""

from __future__ import annotations

import casadi as ca

__all__ = ["HIDDEN", "LANES", "PRELUDE", "mapped_reference", "simd_units", "work_size"]

LANES = 4

_BINARY = {ca.OP_ADD: "+", ca.OP_SUB: "-", ca.OP_MUL: "*", ca.OP_DIV: "/"}
# Per-lane calls of the C library (the rare operations of the model parts).
_UNARY_FN = {ca.OP_SQRT: "sqrt", ca.OP_SIN: "sin", ca.OP_COS: "cos", ca.OP_TAN: "tan",
             ca.OP_ASIN: "asin", ca.OP_ACOS: "acos", ca.OP_ATAN: "atan", ca.OP_EXP: "exp",
             ca.OP_LOG: "log", ca.OP_FABS: "fabs", ca.OP_TANH: "tanh", ca.OP_FLOOR: "floor",
             ca.OP_CEIL: "ceil"}
_BINARY_FN = {ca.OP_POW: "pow", ca.OP_CONSTPOW: "pow", ca.OP_FMIN: "fmin", ca.OP_FMAX: "fmax",
              ca.OP_ATAN2: "atan2", ca.OP_LT: "rti_lt", ca.OP_LE: "rti_le", ca.OP_EQ: "rti_eq",
              ca.OP_NE: "rti_ne", ca.OP_IF_ELSE_ZERO: "rti_if_else_zero"}


def work_size(fn: ca.Function) -> int:
    """Vectors of work the generated function needs."""
    return max(int(fn.sz_w()), 1)


def _statement(fn: ca.Function, k: int) -> str:
    op = fn.instruction_id(k)
    o = fn.instruction_output(k)
    i = fn.instruction_input(k)
    if op == ca.OP_INPUT:
        return f"  w[{o[0]}] = arg[{i[0]}][{i[1]}];"
    if op == ca.OP_OUTPUT:
        return f"  res[{o[0]}][{o[1]}] = w[{i[0]}];"
    if op == ca.OP_CONST:
        return f"  w[{o[0]}] = RTI_V({float(fn.instruction_constant(k))!r});"
    if op in _BINARY:
        return f"  w[{o[0]}] = w[{i[0]}] {_BINARY[op]} w[{i[1]}];"
    if op == ca.OP_SQ:
        return f"  w[{o[0]}] = w[{i[0]}] * w[{i[0]}];"
    if op == ca.OP_TWICE:
        return f"  w[{o[0]}] = w[{i[0]}] + w[{i[0]}];"
    if op == ca.OP_INV:
        return f"  w[{o[0]}] = RTI_V(1.0) / w[{i[0]}];"
    if op == ca.OP_NEG:
        return f"  w[{o[0]}] = -w[{i[0]}];"
    if op == ca.OP_ASSIGN:
        return f"  w[{o[0]}] = w[{i[0]}];"
    if op in _UNARY_FN:
        return f"  w[{o[0]}] = rti_v_{_UNARY_FN[op]}(w[{i[0]}]);"
    if op in _BINARY_FN:
        return f"  w[{o[0]}] = rti_v_{_BINARY_FN[op]}(w[{i[0]}], w[{i[1]}]);"
    raise ValueError(f"{fn.name()}: SX operation {op} has no vector translation")


def _prelude() -> str:
    lines = [f"typedef double rti_v __attribute__((vector_size({8 * LANES})));",
             f"#define RTI_LANES {LANES}",
             "#define RTI_V(c) ((rti_v){" + ", ".join(["(c)"] * LANES) + "})",
             "static inline double rti_lt(double a, double b) { return a < b; }",
             "static inline double rti_le(double a, double b) { return a <= b; }",
             "static inline double rti_eq(double a, double b) { return a == b; }",
             "static inline double rti_ne(double a, double b) { return a != b; }",
             "static inline double rti_if_else_zero(double a, double b) { return a ? b : 0; }"]
    for f in sorted(set(_UNARY_FN.values())):
        lines.append(f"static inline rti_v rti_v_{f}(rti_v a) {{ rti_v r; for (int l = 0; "
                     f"l < RTI_LANES; ++l) r[l] = {f}(a[l]); return r; }}")
    for f in sorted(set(_BINARY_FN.values())):
        lines.append(f"static inline rti_v rti_v_{f}(rti_v a, rti_v b) {{ rti_v r; for (int l "
                     f"= 0; l < RTI_LANES; ++l) r[l] = {f}(a[l], b[l]); return r; }}")
    return "\n".join(lines) + "\n"


#: Declarations the generated functions need (after math.h).
PRELUDE = _prelude()


def mapped_reference(fn: ca.Function, n: int, shared: tuple[int, ...] = ()) -> ca.Function:
    """``fn`` on ``n`` stages as CasADi maps it: inputs and outputs side by side, one column
    block per stage, except the ``shared`` inputs, given once for all stages.

    The signature of :func:`ocp.rk4.mapped_linearisation`, and its interpreted stand-in.
    """
    ins = [ca.MX.sym(fn.name_in(i), fn.sparsity_in(i)) if i in shared else
           ca.MX.sym(fn.name_in(i), ca.repmat(fn.sparsity_in(i), 1, n))
           for i in range(fn.n_in())]
    outs = fn.map(n)(*ins)
    outs = outs if isinstance(outs, (list, tuple)) else [outs]
    return ca.Function(fn.name() + f"_map{n}", ins, list(outs), fn.name_in(), fn.name_out())


#: Functions shared between the translation units of one library, not exported from it.
HIDDEN = '__attribute__((visibility("hidden")))'


def simd_units(fn: ca.Function, name: str, units: int = 2, chunk: int = 4000) -> list[str]:
    """``void name(const rti_v** arg, rti_v** res, rti_v* w)``: ``fn`` on :data:`LANES` lanes,
    with ``w`` a work array of :func:`work_size` vectors, in ``units`` translation units of
    about equal size, each with :data:`PRELUDE`.

    ``arg[i][j]`` holds non-zero j of input i for every lane; outputs likewise (dense outputs
    are all written). The statements are split into functions of ``chunk`` instructions
    (hidden in the library): GCC's time grows faster than linearly with the size of a function
    (one function of 79 k statements took 79 s at -O1).
    """
    if not fn.is_a("SXFunction"):
        raise ValueError(f"{fn.name()} is not an SX Function")
    n = fn.n_instructions()
    chunks = [range(k, min(k + chunk, n)) for k in range(0, max(n, 1), chunk)]
    proto = "(const rti_v** arg, rti_v** res, rti_v* restrict w)"
    per_unit = -(-len(chunks) // max(1, units))
    texts = []
    for u in range(0, len(chunks), per_unit):
        body = [f"/* {fn.name()} on vectors, part {len(texts) + 1}; generated by ocp.simd */",
                "#include <math.h>", PRELUDE]
        for c in range(u, min(u + per_unit, len(chunks))):
            lines = "\n".join(_statement(fn, k) for k in chunks[c])
            body.append(f"{HIDDEN} void {name}_{c}{proto} {{\n{lines}\n}}")
        texts.append("\n".join(body) + "\n")
    calls = "\n".join(f"  {name}_{c}(arg, res, w);" for c in range(len(chunks)))
    decls = "\n".join(f"{HIDDEN} void {name}_{c}{proto};" for c in range(len(chunks)))
    texts[-1] += (f"{decls}\n{HIDDEN} void {name}(const rti_v** arg, rti_v** res, "
                  f"rti_v* w) {{\n{calls}\n}}\n")
    return texts
