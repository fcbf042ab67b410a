"""C generation for one FMU: the CasADi code and ``model_config.h``.

The spec's ``init``, ``step`` and ``output`` are re-wrapped under names prefixed by
the model identifier (``<id>_init`` ...), with dense outputs, so that several FMUs'
symbols never clash and the wrapper can rely on dense results. Two derivative
functions are added (forward mode, exact):

* ``<id>_dder(x, u, p, t, du, dp) -> dy``: d output / d(u, p) at fixed x;
* ``<id>_dder0(x, u, p, t, du, dp) -> dy``: the same through ``x = init(p)``
  (initialization mode; x is ignored).

With Model Exchange (``spec.model_exchange``, see spec.py) four more:

* ``<id>_deriv(x, u, p, t) -> dx_c/dt`` (spec.derivatives);
* ``<id>_update(x, u, p, t) -> x`` (spec.event_update, or x unchanged);
* ``<id>_me_dder(x, u, p, t, dx, du) -> [d(dx_c/dt); dy]``: forward mode along the
  continuous states and the inputs (dx has n_states entries, the wrapper fills x_c's);
* ``<id>_me_dder0(x, u, p, t, du, dp) -> [d(dx_c/dt); dy]`` through ``x = init(p)``.

The derivative variables ``der(<state>)`` are not rows of the variable table (which
FMI 3.0 shares); their value references follow it (:func:`derivative_rows`).

The entry points go to two C files (:func:`generate_casadi`), compiled in parallel: ``<id>_model.c`` with the
functions a simulation step runs (init, step, output, deriv, update: CasADi's flat SX code when the model is SX)
and ``<id>_model_ad.c`` with the directional derivatives (:data:`AD_ENTRY_POINTS`), MX graphs that call the
forward-mode functions CasADi derives from ``output`` (and ``init``, ``derivatives``): the model's expression
graph is generated once per file instead of being expanded into each derivative (a 7-joint arm's RNS controller
went from 290 000 lines of C to 81 000, bit for bit the same values). The builder compiles the derivative file at
:data:`AD_OPT_LEVEL`.

``model_config.h`` is the per-FMU data of the generic wrapper (see cosimulation.h). The FMI 3.0 FMU adds, from the
end of this module, ``<id>_adjoint.c`` (reverse mode: :func:`adjoint_functions`, :func:`generate_adjoint`) and
``model_config3.h`` (:func:`config_header3`, over the FMI 3.0 variables of variables3.py).
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .spec import FmuSpec, Variable

KINDS = ("parameter", "input", "output")
C_TYPES = {"Real": "CFG_TYPE_REAL", "Integer": "CFG_TYPE_INTEGER", "Boolean": "CFG_TYPE_BOOLEAN"}
C_VARIABILITY = {"fixed": "CFG_VAR_FIXED", "tunable": "CFG_VAR_TUNABLE",
                 "discrete": "CFG_VAR_DISCRETE", "continuous": "CFG_VAR_CONTINUOUS"}
ENTRY_POINTS = ("init", "step", "output", "output_fast", "dder", "dder0")
ME_ENTRY_POINTS = ("deriv", "update", "me_dder", "me_dder0")
# The directional derivatives (fmi2GetDirectionalDerivative; no simulation step calls them): their own C file,
# <id>_model_ad.c (AD_SUFFIX), compiled at AD_OPT_LEVEL: -O1 compiles it about 3x faster than -O2 (a 7-joint
# arm's RNS controller: 8 s against 23 s of CPU) and, without fast-math, computes the same IEEE values.
AD_ENTRY_POINTS = ("dder", "dder0", "me_dder", "me_dder0")
AD_SUFFIX = "_model_ad"
AD_OPT_LEVEL = "-O1"

# CodeGenerator options (CasADi 3.8). with_mem=False: no memory objects, no
# static state; with_export=False: the generated functions get no export
# attribute (only fmi2* are exported, via -fvisibility=hidden); prefix:
# internal symbols (casadi_f0, casadi_s0, ...) get the model identifier.
# Each generated file of an FMU has its own prefix (``<id>_``, ``<id>_ad_``): CasADi also emits a few non-static
# helpers (casadi_version, ..._copy) under it, which would clash between the two files.
# avoid_stack (``work_in_memory``): an SX function's intermediate values in the caller's work array w instead of
# local variables. The FMUs keep them in locals (issue 21 item 1: the compiler puts them in registers and the
# stack frame; stores to w[] it must keep, and check against every pointer, are what made the large files slow
# to compile and the code slow to run). Measured on the Panda (gcc 12, one compiler process): the RNS
# controller's derivative file 34.7 -> 10.6 s of CPU at -O1, its step file 13.9 -> 9.9 s at -O2; the C harness
# (CPU time at the bench's inputs, best of 5) RNS-C 7.5 -> 6.9 us, OS-C 3.3 -> 3.2 us, the plant's 1 ms step
# 70 -> 50 us; the same operations in the same order, so the same IEEE values. Stack frames (gcc -fstack-usage,
# -O1): the Panda RNS-C law 6.8 kB, its forward derivative 36 kB. The embedded export (export_c) keeps its work
# in the caller-owned work struct (work_in_memory=True), as docs/embedded-c.md describes.
def codegen_options(model_identifier: str, prefix: str | None = None, work_in_memory: bool = False) -> dict:
    return {"with_header": True, "casadi_real": "double", "casadi_int": "long long int",
            "prefix": prefix or f"{model_identifier}_", "with_mem": False, "with_export": False,
            "cpp": False, "main": False, "mex": False, "indent": 2, "verbose": False,
            "avoid_stack": bool(work_in_memory)}


class SpecError(ValueError):
    """An FmuSpec the builder refuses (named variable and reason in the message)."""


@dataclass
class Row:
    """One scalar variable of the FMU, in value-reference order."""
    vr: int
    kind: str              # parameter | input | output
    index: int             # into p, u or y
    var: Variable
    variability: str       # as written to modelDescription.xml


def rows(spec: FmuSpec) -> list[Row]:
    """The variable table: parameters, inputs, outputs; VR = position (0-based)."""
    out: list[Row] = []
    for kind, vs in zip(KINDS, (spec.parameters, spec.inputs, spec.outputs)):
        for i, v in enumerate(vs):
            out.append(Row(len(out), kind, i, v, _variability(kind, v)))
    return out


DERIVATIVE_UNITS = {"rad": "rad/s", "rad/s": "rad/s2", "m": "m/s", "m/s": "m/s2", "": "1/s", "1": "1/s"}


def derivative_rows(spec: FmuSpec, table: list[Row]) -> list[Row]:
    """The local variables ``der(<state>)`` of Model Exchange, after the table (VR = len(table) + i).

    kind "local", index i into dx_c/dt; empty without Model Exchange."""
    if not spec.model_exchange:
        return []
    by_name = {r.var.name: r for r in table}
    out = []
    for i, name in enumerate(spec.state_variables):
        sv = by_name[name].var
        unit = DERIVATIVE_UNITS.get(sv.unit, f"{sv.unit}/s")
        out.append(Row(len(table) + i, "local", i,
                       Variable(f"der({name})", None, unit, f"time derivative of {name}"), "continuous"))
    return out


def state_rows(spec: FmuSpec, table: list[Row]) -> list[Row]:
    """The output rows that are the continuous states x_c, in state order."""
    by_name = {r.var.name: r for r in table}
    return [by_name[n] for n in spec.state_variables]


def _variability(kind: str, v: Variable) -> str:
    if v.type not in C_TYPES:
        raise SpecError(f"{v.name}: type {v.type!r} is not Real, Integer or Boolean")
    if kind == "parameter":
        if v.variability not in ("fixed", "tunable"):
            raise SpecError(f"parameter {v.name}: variability must be 'fixed' or 'tunable', "
                            f"not {v.variability!r}")
        return v.variability
    if v.variability not in ("continuous", "discrete"):
        raise SpecError(f"{kind} {v.name}: variability must be 'continuous' or 'discrete', "
                        f"not {v.variability!r}")
    # FMI 2.0 section 2.2.7: only Real variables can be continuous; the spec's
    # default 'continuous' on an Integer/Boolean means discrete.
    return v.variability if v.type == "Real" else "discrete"


@dataclass(frozen=True)
class Enumeration:
    """An option variable shown as an FMI 2.0 Enumeration (an Integer inside the FMU)."""
    type_name: str                             # the SimpleType's name (declaredType)
    items: tuple[tuple[str, int, str], ...]    # (name, value, description), values min, min + 1, ..., max
    description: str = ""

    @property
    def min(self) -> int:
        return self.items[0][1]

    @property
    def max(self) -> int:
        return self.items[-1][1]


def enumerations(spec: FmuSpec) -> dict[str, Enumeration]:
    """``spec.extra["enumerations"]``, checked: variable name -> :class:`Enumeration`.

    The spec declares ``{variable name: (type name, [(item name, value, description), ...])}``
    (or ``{"type": ..., "items": [...], "description": ...}``) for Integer parameters or
    inputs. The item values must be consecutive integers (sorted here) containing the start
    value, and any min/max of the variable must be those of the items: the wrapper checks
    an Enumeration as the Integer it is, by its range, so the range must be the item set."""
    raw = (spec.extra or {}).get("enumerations") or {}
    by_name = {v.name: (kind, v) for kind, vs in zip(KINDS, (spec.parameters, spec.inputs, spec.outputs))
               for v in vs}
    out: dict[str, Enumeration] = {}
    for name, decl in raw.items():
        if name not in by_name:
            raise SpecError(f"enumeration {name!r}: no such variable")
        kind, v = by_name[name]
        if isinstance(decl, dict):
            type_name, items, text = decl.get("type"), decl.get("items"), decl.get("description", "")
        else:
            type_name, items, text = (tuple(decl) + ("",))[:3]
        where = f"{kind} {name}: enumeration {type_name!r}"
        if v.type != "Integer" or kind == "output":
            raise SpecError(f"{where} needs an Integer parameter or input (it is a {v.type} {kind})")
        if not isinstance(type_name, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.]*", type_name):
            raise SpecError(f"{where}: the type name must be an identifier")
        norm = []
        for item in items or ():
            if len(item) not in (2, 3):
                raise SpecError(f"{where}: an item is (name, value[, description]), not {item!r}")
            iname, value, idesc = (tuple(item) + ("",))[:3]
            if not isinstance(iname, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", iname):
                raise SpecError(f"{where}: item name {iname!r} is not an identifier")
            if isinstance(value, bool) or not isinstance(value, int):
                raise SpecError(f"{where}: item {iname} has value {value!r}, not an int")
            if any(ch in str(idesc) for ch in '\n'):
                raise SpecError(f"{where}: item {iname}: one-line description expected")
            norm.append((iname, value, str(idesc)))
        norm.sort(key=lambda it: it[1])
        values = [it[1] for it in norm]
        if not norm or values != list(range(values[0], values[0] + len(values))):
            raise SpecError(f"{where}: item values {values} must be consecutive integers (at least one)")
        if len({it[0] for it in norm}) != len(norm):
            raise SpecError(f"{where}: duplicate item names")
        if v.start is None or float(v.start) not in values:
            raise SpecError(f"{where}: start {v.start!r} is not an item value {values}")
        for bname, b, want in (("min", v.min, values[0]), ("max", v.max, values[-1])):
            if b is not None and float(b) != want:
                raise SpecError(f"{where}: {bname} {b!r} differs from the items' {want}")
        out[name] = Enumeration(type_name, tuple(norm), str(text))
    types: dict[str, Enumeration] = {}
    for e in out.values():
        if types.setdefault(e.type_name, e) != e:
            raise SpecError(f"enumeration type {e.type_name!r} declared twice with different items")
    return out


def validate(spec: FmuSpec) -> list[Row]:
    """Check the spec against the contract of spec.py; return the variable table."""
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", spec.model_identifier or ""):
        raise SpecError(f"model_identifier {spec.model_identifier!r} is not a C identifier")
    table = rows(spec)
    if not table:
        raise SpecError("an FMU needs at least one variable")
    names = [r.var.name for r in table]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SpecError(f"duplicate variable names: {dup}")
    for r in table:
        v = r.var
        if not v.name or any(ch in v.name for ch in '"<>&\n'):
            raise SpecError(f"bad variable name {v.name!r}")
        if not v.description:
            raise SpecError(f"{r.kind} {v.name}: a description is required")
        if r.kind != "output":
            if v.start is None:
                raise SpecError(f"{r.kind} {v.name}: a start value is required")
            if not _finite(v.start):
                raise SpecError(f"{r.kind} {v.name}: start {v.start!r} is not finite")
            if v.type == "Integer" and float(v.start) != int(v.start):
                raise SpecError(f"{r.kind} {v.name}: Integer start {v.start!r} is not an integer")
    nx, nu, np_, ny = spec.n_states, len(spec.inputs), len(spec.parameters), len(spec.outputs)
    if not isinstance(nx, int) or nx < 0:
        raise SpecError(f"n_states = {nx!r} must be an int >= 0")
    _check_fn(spec.init, "init", [np_], [nx])
    _check_fn(spec.step, "step", [nx, nu, np_, 1, 1], [nx])
    _check_fn(spec.output, "output", [nx, nu, np_, 1], [ny])
    enumerations(spec)
    _validate_me(spec, table)
    if spec.substep_parameter is not None:
        sub = [r for r in table if r.kind == "parameter" and r.var.name == spec.substep_parameter]
        if not sub or sub[0].var.type != "Real":
            raise SpecError(f"substep_parameter {spec.substep_parameter!r} is not a Real parameter")
        if not float(sub[0].var.start) > 0:
            raise SpecError(f"substep_parameter {spec.substep_parameter!r} must start > 0")
    return table


def _validate_me(spec: FmuSpec, table: list[Row]) -> None:
    """The Model Exchange part of the contract (spec.py)."""
    if not spec.model_exchange:
        if spec.derivatives is not None or spec.event_update is not None or spec.state_variables:
            raise SpecError("derivatives/event_update/state_variables given but model_exchange is False")
        return
    nx, nu, np_, nxc = spec.n_states, len(spec.inputs), len(spec.parameters), spec.n_cstates
    if spec.derivatives is not None:
        _check_fn(spec.derivatives, "derivatives", [nx, nu, np_, 1], [nxc])
    if nxc > nx:
        raise SpecError(f"derivatives: {nxc} continuous states, more than n_states = {nx}")
    if spec.event_update is not None:
        _check_fn(spec.event_update, "event_update", [nx, nu, np_, 1], [nx])
    names = list(spec.state_variables)
    if len(names) != nxc or len(set(names)) != nxc:
        raise SpecError(f"state_variables: {len(names)} distinct names needed, one per continuous state ({nxc})")
    by_name = {r.var.name: r for r in table}
    for n in names:
        r = by_name.get(n)
        if r is None or r.kind != "output" or r.var.type != "Real" or r.variability != "continuous":
            raise SpecError(f"state variable {n!r} is not a continuous Real output")
    if nxc == 0:
        return
    # the state outputs must equal x_c: checked at the start values with x_c moved off init(p)
    p0 = np.array([float(v.start) for v in spec.parameters])
    u0 = np.array([float(v.start) for v in spec.inputs])
    x = np.array(spec.init(p0)).ravel()
    x[:nxc] += 1e-3 * np.arange(1, nxc + 1)
    y = np.array(spec.output(x, u0, p0, 0.0)).ravel()
    got = y[[r.index for r in state_rows(spec, table)]]
    if not np.allclose(got, x[:nxc], rtol=0, atol=1e-12):
        raise SpecError(f"state_variables {names} do not equal the first {nxc} entries of the state "
                        f"(output gives {got}, x_c = {x[:nxc]})")


def _finite(x) -> bool:
    try:
        return abs(float(x)) < float("inf")
    except (TypeError, ValueError):
        return False


def _check_fn(f: ca.Function, what: str, n_in: list[int], n_out: list[int]) -> None:
    if not isinstance(f, ca.Function):
        raise SpecError(f"{what} is not a casadi.Function")
    if f.n_in() != len(n_in) or f.n_out() < len(n_out):
        raise SpecError(f"{what}: {f.n_in()} inputs / {f.n_out()} outputs, expected "
                        f"{len(n_in)} / {len(n_out)}")
    for i, n in enumerate(n_in):
        sp = f.sparsity_in(i)
        if sp.numel() != n or (n > 0 and sp.size2() != 1):
            raise SpecError(f"{what}: input {i} ({f.name_in(i)}) is {sp.size1()}x{sp.size2()}, "
                            f"expected {n}x1")
    for i, n in enumerate(n_out):
        sp = f.sparsity_out(i)
        if sp.numel() != n or (n > 0 and sp.size2() != 1):
            raise SpecError(f"{what}: output {i} ({f.name_out(i)}) is {sp.size1()}x{sp.size2()}, "
                            f"expected {n}x1")


def _rename(f: ca.Function, name: str, keep_outputs: int = 1) -> ca.Function:
    """f under a new name, first ``keep_outputs`` outputs, densified."""
    args = f.sx_in() if f.is_a("SXFunction") else f.mx_in()
    outs = f.call(args)[:keep_outputs]
    return ca.Function(name, args, [ca.densify(o) for o in outs],
                       [f"i{i}" for i in range(len(args))], [f"o{i}" for i in range(keep_outputs)])


def _check_fast_outputs(spec: FmuSpec) -> None:
    """output_fast gives output's first entries (at the start values: a wrong order or count fails the build)."""
    m = spec.n_fast_outputs
    if not 0 < m <= len(spec.outputs):
        raise ValueError(f"{spec.model_identifier}: output_fast gives {m} outputs, not 1..{len(spec.outputs)}")
    p = [v.start if v.start is not None else 0.0 for v in spec.parameters]
    u = [v.start if v.start is not None else 0.0 for v in spec.inputs]
    x = spec.init(p)
    full = np.array(spec.output(x, u, p, 0.0)).ravel()[:m]
    fast = np.array(spec.output_fast(x, u, p, 0.0)).ravel()
    if not np.array_equal(full, fast, equal_nan=True):
        bad = [spec.outputs[i].name for i in range(m)
               if not (full[i] == fast[i] or np.isnan(full[i]) and np.isnan(fast[i]))]
        raise ValueError(f"{spec.model_identifier}: output_fast differs from output's first {m} entries at the "
                         f"start values ({', '.join(bad[:4])})")


def entry_functions(spec: FmuSpec) -> dict[str, ca.Function]:
    """The five C entry points, keyed by ENTRY_POINTS."""
    mid = spec.model_identifier
    nx, nu, np_ = spec.n_states, len(spec.inputs), len(spec.parameters)
    init = _rename(spec.init, f"{mid}_init")
    step = _rename(spec.step, f"{mid}_step")
    output = _rename(spec.output, f"{mid}_output")
    x = ca.MX.sym("x", nx)
    u = ca.MX.sym("u", nu)
    p = ca.MX.sym("p", np_)
    t = ca.MX.sym("t")
    du = ca.MX.sym("du", nu)
    dp = ca.MX.sym("dp", np_)

    def fwd(y):  # forward-mode directional derivative along (du, dp)
        return ca.densify(ca.jtimes(y, u, du) + ca.jtimes(y, p, dp))

    y = output(x, u, p, t)
    y0 = output(init(p), u, p, t)
    names = ["x", "u", "p", "t", "du", "dp"]
    # MX graphs calling output's (and init's) forward-mode functions, not expanded: the model's graph is
    # generated once, not copied into each derivative (see the module docstring)
    dder = ca.Function(f"{mid}_dder", [x, u, p, t, du, dp], [fwd(y)], names, ["dy"])
    dder0 = ca.Function(f"{mid}_dder0", [x, u, p, t, du, dp], [fwd(y0)], names, ["dy"])
    sx = all(f.is_a("SXFunction") for f in (spec.init, spec.output))
    fns = {"init": init, "step": step, "output": output, "dder": dder, "dder0": dder0}
    if spec.output_fast is not None:
        _check_fast_outputs(spec)
        fns["output_fast"] = _rename(spec.output_fast, f"{mid}_output_fast")
    if spec.model_exchange:
        # flat SX for algebraic blocks; with dynamics an MX graph calling the model's ODE and its derivative
        fns.update(_me_functions(spec, init, output, sx and spec.derivatives is None))
    return fns


def _me_functions(spec: FmuSpec, init: ca.Function, output: ca.Function, sx: bool) -> dict[str, ca.Function]:
    """deriv, update, me_dder, me_dder0 (ME_ENTRY_POINTS) from the spec's functions."""
    mid = spec.model_identifier
    nx, nu, np_, nxc = spec.n_states, len(spec.inputs), len(spec.parameters), spec.n_cstates
    x, u, p, t = ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("p", np_), ca.MX.sym("t")
    dx, du, dp = ca.MX.sym("dx", nx), ca.MX.sym("du", nu), ca.MX.sym("dp", np_)
    names = ["x", "u", "p", "t"]

    def xdot(xx):
        return spec.derivatives(xx, u, p, t) if spec.derivatives is not None else ca.MX(0, 1)

    def fwd(e, pairs):
        out = ca.MX.zeros(e.numel(), 1)
        for var, d in pairs:
            if var.numel():
                out = out + ca.jtimes(e, var, d)
        return ca.densify(out)

    deriv = ca.Function(f"{mid}_deriv", [x, u, p, t], [ca.densify(xdot(x))], names, ["xdot"])
    new_x = spec.event_update(x, u, p, t) if spec.event_update is not None else x
    update = ca.Function(f"{mid}_update", [x, u, p, t], [ca.densify(new_x)], names, ["x_next"])
    both = ca.vertcat(xdot(x), output(x, u, p, t))
    x0 = init(p)
    both0 = ca.vertcat(xdot(x0), output(x0, u, p, t))
    me_dder = ca.Function(f"{mid}_me_dder", [x, u, p, t, dx, du], [fwd(both, [(x, dx), (u, du)])],
                          names + ["dx", "du"], ["dz"])
    me_dder0 = ca.Function(f"{mid}_me_dder0", [x, u, p, t, du, dp], [fwd(both0, [(u, du), (p, dp)])],
                           names + ["du", "dp"], ["dz"])
    fns = {"deriv": deriv, "update": update, "me_dder": me_dder, "me_dder0": me_dder0}
    if sx:   # flat SX for what a step runs; the derivatives stay MX graphs calling the model's forward functions
        fns["deriv"], fns["update"] = deriv.expand(), update.expand()
    return fns


def generated_names(model_identifier: str) -> list[tuple[str, str, tuple[str, ...]]]:
    """(C file, header, entry points) of each file generate_casadi writes: the step's functions, then the
    directional derivatives (AD_SUFFIX)."""
    hot = tuple(k for k in ENTRY_POINTS + ME_ENTRY_POINTS if k not in AD_ENTRY_POINTS)
    return [(f"{model_identifier}{base}.c", f"{model_identifier}{base}.h", keys)
            for base, keys in (("_model", hot), (AD_SUFFIX, AD_ENTRY_POINTS))]


# The wrapper promises no heap use and no mutable globals: generated code with any of these is refused.
FORBIDDEN_C = ("malloc", "calloc", "realloc", "free(", "static casadi_real casadi_", "static casadi_int casadi_")


def write_c(mid: str, c_name: str, prefix: str | None, functions, directory, what: str = "generated code") -> None:
    """Generate ``directory/c_name`` (and its header) of ``functions`` with one CasADi CodeGenerator (the project's
    options, internal symbols under ``prefix``, default ``<mid>_``); SpecError when the code uses FORBIDDEN_C."""
    gen = ca.CodeGenerator(c_name, codegen_options(mid, prefix))
    for f in functions:
        gen.add(f)
    gen.generate(str(directory) + "/")
    c_text = (directory / c_name).read_text()
    for bad in FORBIDDEN_C:
        if bad in c_text.replace("static const", ""):
            raise SpecError(f"{what} of {mid} uses {bad!r}: needs heap or global state")


def generate_casadi(spec: FmuSpec, fns: dict[str, ca.Function], directory) -> tuple[list[str], list[str]]:
    """Write ``<id>_model.c``/``.h`` (init, step, output, deriv, update) and ``<id>_model_ad.c``/``.h`` (the
    directional derivatives) into directory, one CasADi CodeGenerator each (a file's internal symbols are static,
    so the two never clash); return ([C files], [headers]) of those written."""
    mid = spec.model_identifier
    c_names, h_names = [], []
    for c_name, h_name, keys in generated_names(mid):
        present = [k for k in keys if k in fns]
        if not present:
            continue
        write_c(mid, c_name, f"{mid}_ad_" if AD_SUFFIX in c_name else None, [fns[k] for k in present], directory)
        c_names.append(c_name)
        h_names.append(h_name)
    return c_names, h_names


def work_sizes(fns: dict[str, ca.Function]) -> dict[str, int]:
    return {"arg": max(max(f.sz_arg() for f in fns.values()), 6),
            "res": max(max(f.sz_res() for f in fns.values()), 1),
            "iw": max(f.sz_iw() for f in fns.values()),
            "w": max(f.sz_w() for f in fns.values())}


def _c_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _c_double(x: float) -> str:
    r = repr(float(x))
    return r if any(ch in r for ch in ".eE") else r + ".0"


def guid_hash(guid: str) -> int:
    """FNV-1a, 32 bit, of the GUID's bytes: what the wrapper's guid_hash() computes."""
    h = 2166136261
    for b in guid.encode():
        h = ((h ^ b) * 16777619) & 0xFFFFFFFF
    return h


def _bounds(r: Row) -> tuple[str, str]:
    """C text of (min, max) of a row of the variable table.

    Inclusive; None is unbounded (-HUGE_VAL / HUGE_VAL). Boolean variables are 0..1
    whatever the spec says (FMI 2.0 has no min/max on Boolean). The wrapper refuses
    a set value, a restored state or an initialisation outside them; a start value
    outside them could never be used and is a SpecError."""
    v = r.var
    if v.type == "Boolean":
        return _c_double(0.0), _c_double(1.0)
    lo = hi = None
    for name, b in (("min", v.min), ("max", v.max)):
        if b is None:
            continue
        if isinstance(b, bool) or not _finite(b):
            raise SpecError(f"{r.kind} {v.name}: {name} {b!r} is not a finite number (None: unbounded)")
        if v.type == "Integer" and float(b) != int(b):
            raise SpecError(f"{r.kind} {v.name}: Integer {name} {b!r} is not an integer")
        if name == "min":
            lo = float(b)
        else:
            hi = float(b)
    if lo is not None and hi is not None and lo > hi:
        raise SpecError(f"{r.kind} {v.name}: min {lo!r} > max {hi!r}")
    if r.kind != "output" and v.start is not None:
        if (lo is not None and float(v.start) < lo) or (hi is not None and float(v.start) > hi):
            raise SpecError(f"{r.kind} {v.name}: start {v.start!r} is outside [min, max] = "
                            f"[{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]")
    return (_c_double(lo) if lo is not None else "-HUGE_VAL",
            _c_double(hi) if hi is not None else "HUGE_VAL")


def _me_config(spec: FmuSpec, table: list[Row]) -> list[str]:
    """The Model Exchange part of model_config.h: sizes, the state variables' VRs, the der() names."""
    lines = ["", "/* Model Exchange (FMI 2.0 section 3): 0 = co-simulation only. The continuous states are",
             " * x[0 .. CFG_N_CSTATES-1]; der(state i) has value reference CFG_N_VARS + i. */",
             f"#define CFG_HAS_ME {int(bool(spec.model_exchange))}",
             f"#define CFG_N_CSTATES {spec.n_cstates}",
             "#define CFG_N_EVENT_INDICATORS 0"]
    if spec.model_exchange and spec.n_cstates:
        vrs = ", ".join(f"{r.vr}u" for r in state_rows(spec, table))
        names = ", ".join(_c_string(r.var.name) for r in derivative_rows(spec, table))
        lines += [f"#define CFG_STATE_VRS {{{vrs}}}", f"#define CFG_DER_NAMES {{{names}}}"]
    return lines


def _size_checks(tag: str, keys, fns: dict[str, ca.Function]) -> list[str]:
    """C typedefs that fail to compile when an entry point's CasADi work size exceeds the ``<TAG>_SZ_*`` one."""
    lines = []
    for key in [k for k in keys if k in fns]:
        n = fns[key].name()
        for s in ("ARG", "RES", "IW", "W"):
            lines.append(f"typedef char {tag}_check_{key}_{s.lower()}[({n}_SZ_{s} <= {tag.upper()}_SZ_{s}) ? 1 : -1];")
    return lines


def config_header(spec: FmuSpec, table: list[Row], fns: dict[str, ca.Function], guid: str,
                  casadi_header) -> str:
    """The text of ``model_config.h``; ``casadi_header``: the header (or list of headers) generate_casadi wrote."""
    headers = [casadi_header] if isinstance(casadi_header, str) else list(casadi_header)
    mid = spec.model_identifier
    enums = enumerations(spec)
    sz = work_sizes(fns)
    sub = -1
    if spec.substep_parameter is not None:
        sub = next(r.index for r in table if r.kind == "parameter"
                   and r.var.name == spec.substep_parameter)
    kinds = {"parameter": "CFG_KIND_PARAMETER", "input": "CFG_KIND_INPUT", "output": "CFG_KIND_OUTPUT"}
    lines = [
        f"/* model_config.h: the variable table and sizes of FMU {mid}.",
        " * Generated by rnsfmu.fmu.builder; do not edit. Types: cosimulation.h. */",
        "#ifndef RNSFMU_MODEL_CONFIG_H",
        "#define RNSFMU_MODEL_CONFIG_H",
        "",
        *[f'#include "{h}"' for h in headers],
        "",
        f"#define CFG_MODEL_IDENTIFIER {_c_string(mid)}",
        f"#define CFG_GUID {_c_string(guid)}",
        f"#define CFG_N_STATES {spec.n_states}",
        f"#define CFG_N_INPUTS {len(spec.inputs)}",
        f"#define CFG_N_PARAMS {len(spec.parameters)}",
        f"#define CFG_N_OUTPUTS {len(spec.outputs)}",
        "/* the leading outputs CFG_FN_OUTPUT_FAST computes alone (all: there is none) */",
        f"#define CFG_NY_FAST {spec.n_fast_outputs}",
        f"#define CFG_N_VARS {len(table)}",
        "/* index in p of the parameter giving the largest substep, -1: one substep per doStep */",
        f"#define CFG_SUBSTEP_PARAM {sub}",
        f"#define CFG_SUBSTEP_NAME {_c_string(spec.substep_parameter or '')}",
        "",
        "/* CasADi entry points (casadi_real = double) */",
    ]
    for key in ENTRY_POINTS + ME_ENTRY_POINTS:
        if key in fns:
            lines.append(f"#define CFG_FN_{key.upper()} {fns[key].name()}")
    lines += [
        "",
        "/* work sizes: the largest Function.sz_arg/sz_res/sz_iw/sz_w of the entry points */",
        f"#define CFG_SZ_ARG {sz['arg']}",
        f"#define CFG_SZ_RES {sz['res']}",
        f"#define CFG_SZ_IW {sz['iw']}",
        f"#define CFG_SZ_W {sz['w']}",
    ]
    lines += _size_checks("cfg", ENTRY_POINTS + ME_ENTRY_POINTS, fns)   # cross-check with the CasADi header
    lines += _me_config(spec, table)
    lines += ["", "/* FNV-1a 32 of CFG_GUID: the per-FMU part of the instance tag (checked at start-up) */",
              f"#define CFG_GUID_HASH {guid_hash(guid):#010x}ul",
              "", "/* {vr, kind, index, type, variability, start, min, max, name};",
              " * min/max inclusive, -HUGE_VAL/HUGE_VAL: unbounded (math.h comes first) */",
              "#define CFG_VARIABLES { \\"]
    for r in table:
        start = 0.0 if r.kind == "output" or r.var.start is None else float(r.var.start)
        if r.var.type == "Boolean" and r.kind != "output":
            start = 1.0 if start else 0.0
        lo, hi = _bounds(r)
        if r.var.name in enums:  # an Enumeration's range is its item set
            lo, hi = _c_double(enums[r.var.name].min), _c_double(enums[r.var.name].max)
        lines.append(f"    {{{r.vr}u, {kinds[r.kind]}, {r.index}u, {C_TYPES[r.var.type]}, "
                     f"{C_VARIABILITY[r.variability]}, {_c_double(start)}, {lo}, {hi}, "
                     f"{_c_string(r.var.name)}}}, \\")
    lines += ["}", "", "#endif /* RNSFMU_MODEL_CONFIG_H */", ""]
    return "\n".join(lines)


# ------------------------------------------------------------------ FMI 3.0: adjoint code and model_config3.h
#
# fmi3GetAdjointDerivative (FMI 3.0 section 3.2.6): CasADi's reverse mode of the output function,
# ``<id>_ader(x, u, p, t, ybar) -> (ubar, pbar)`` = (dy/du^T ybar, dy/dp^T ybar) at fixed x and ``<id>_ader0``
# through x = init(p) (initialization mode), generated into ``<id>_adjoint.c`` with the project's codegen options
# (own symbol prefix). With Model Exchange the adjoint of [dx_c/dt; y] w.r.t. (x, u, p) is ``<id>_me_ader`` /
# ``<id>_me_ader0``. The directional derivatives are the FMI 2.0 FMU's ``<id>_dder``/``<id>_dder0``.

TIME_VR = 0                 # the FMI 3.0 value reference of time (variables3)
C_TYPES3 = {"Float64": "CFG3_FLOAT64", "Int32": "CFG3_INT32", "Boolean": "CFG3_BOOLEAN",
            "Enumeration": "CFG3_ENUMERATION"}
ADJOINT_POINTS = ("ader", "ader0")
ME_ADJOINT_POINTS = ("me_ader", "me_ader0")


def adjoint_functions(spec: FmuSpec) -> dict[str, ca.Function]:
    """``<id>_ader(x, u, p, t, ybar) -> (ubar, pbar)`` and ``<id>_ader0`` (x = init(p)): reverse mode."""
    mid = spec.model_identifier
    nx, nu, np_, ny = spec.n_states, len(spec.inputs), len(spec.parameters), len(spec.outputs)
    x, u, p, t = ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("p", np_), ca.MX.sym("t")
    yb = ca.MX.sym("ybar", ny)

    def rev(y):  # J^T ybar w.r.t. u and p (CasADi reverse mode)
        return [ca.densify(ca.jtimes(y, u, yb, True)), ca.densify(ca.jtimes(y, p, yb, True))]

    names = ["x", "u", "p", "t", "ybar"]
    y = spec.output(x, u, p, t)
    y0 = spec.output(spec.init(p), u, p, t)
    ader = ca.Function(f"{mid}_ader", [x, u, p, t, yb], rev(y), names, ["ubar", "pbar"])
    ader0 = ca.Function(f"{mid}_ader0", [x, u, p, t, yb], rev(y0), names, ["ubar", "pbar"])
    out = {"ader": ader, "ader0": ader0}
    if spec.model_exchange:
        # z = [dx_c/dt; y]: (x, u, p, t, zbar) -> (xbar, ubar, pbar) and, through x = init(p), -> (ubar, pbar)
        zb = ca.MX.sym("zbar", spec.n_cstates + ny)

        def z(xx):
            xdot = spec.derivatives(xx, u, p, t) if spec.derivatives is not None else ca.MX(0, 1)
            return ca.vertcat(xdot, spec.output(xx, u, p, t))

        zz = z(x)
        out["me_ader"] = ca.Function(f"{mid}_me_ader", [x, u, p, t, zb],
                                     [ca.densify(ca.jtimes(zz, x, zb, True)), ca.densify(ca.jtimes(zz, u, zb, True)),
                                      ca.densify(ca.jtimes(zz, p, zb, True))], names[:4] + ["zbar"],
                                     ["xbar", "ubar", "pbar"])
        z0 = z(spec.init(p))
        out["me_ader0"] = ca.Function(f"{mid}_me_ader0", [x, u, p, t, zb],
                                      [ca.densify(ca.jtimes(z0, u, zb, True)), ca.densify(ca.jtimes(z0, p, zb, True))],
                                      names[:4] + ["zbar"], ["ubar", "pbar"])
    if all(f.is_a("SXFunction") for f in (spec.init, spec.output)) and (
            spec.derivatives is None or spec.derivatives.is_a("SXFunction")):
        out = {k: f.expand() for k, f in out.items()}   # SX models: flat SX code, no nested calls
    return out


def generate_adjoint(spec: FmuSpec, fns: dict[str, ca.Function], directory) -> tuple[str, str]:
    """Write ``<id>_adjoint.c``/``.h`` (own internal prefix, same options as the model code)."""
    mid = spec.model_identifier
    base = f"{mid}_adjoint"
    write_c(mid, f"{base}.c", f"{mid}_adj_", [fns[k] for k in ADJOINT_POINTS + ME_ADJOINT_POINTS if k in fns],
            directory, "generated adjoint code")
    return f"{base}.c", f"{base}.h"


def config_header3(spec: FmuSpec, vars3: list, fns: dict[str, ca.Function], adj: dict[str, ca.Function],
                   adjoint_header: str, ders: list = ()) -> str:
    """``model_config3.h``: the FMI 3.0 variables (variables3.variables3, with the der() ones of variables3.states3)
    over model_config.h's rows, the adjoint entry points.

    Its first comment names builder3, the module that wrote it before issue 22 merged it into builder.py: kept so
    that the FMI 3.0 sources stay byte-identical (tests/test_fmu_writer_identity.py)."""
    sz = work_sizes({**fns, **adj})
    lines = [
        f"/* model_config3.h: the FMI 3.0 variables of FMU {spec.model_identifier} over the rows of",
        " * model_config.h (CFG_VARIABLES). Generated by rnsfmu.fmu.builder3; do not edit. Types: fmi3Functions.c. */",
        "#ifndef RNSFMU_MODEL_CONFIG3_H",
        "#define RNSFMU_MODEL_CONFIG3_H",
        "",
        f'#include "{adjoint_header}"',
        "",
        f"#define CFG3_N_VARS {len(vars3) + 1 + len(ders)}",
        f"#define CFG3_TIME_VR {TIME_VR}u",
        "/* reverse mode of the output function: (x, u, p, t, ybar) -> (ubar, pbar) */",
        f"#define CFG3_FN_ADER {adj['ader'].name()}",
        f"#define CFG3_FN_ADER0 {adj['ader0'].name()}",
    ]
    if "me_ader" in adj:
        lines += ["/* Model Exchange: reverse mode of [dx_c/dt; y]: (x, u, p, t, zbar) -> (xbar, ubar, pbar); */",
                  "/* through x = init(p): -> (ubar, pbar) */",
                  f"#define CFG3_FN_ME_ADER {adj['me_ader'].name()}",
                  f"#define CFG3_FN_ME_ADER0 {adj['me_ader0'].name()}"]
    lines += [
        "/* work sizes: the largest of every entry point of model_config.h and the adjoints */",
        f"#define CFG3_SZ_ARG {sz['arg']}",
        f"#define CFG3_SZ_RES {max(sz['res'], 3)}",
        f"#define CFG3_SZ_IW {sz['iw']}",
        f"#define CFG3_SZ_W {sz['w']}",
    ]
    lines += _size_checks("cfg3", ADJOINT_POINTS + ME_ADJOINT_POINTS, adj)
    lines += ["", "/* {vr, first row of CFG_VARIABLES (-1: time, -2: a der() variable), number of elements, type,",
              " *  first index in x_c (a continuous state) or in dx_c/dt (a der() variable), else -1; name} */",
              "#define CFG3_VARIABLES { \\",
              f'    {{{TIME_VR}u, -1, 1u, CFG3_FLOAT64, -1, "time"}}, \\']
    for v in list(vars3) + list(ders):
        first = -2 if v.der_of is not None else v.rows[0].vr
        lines.append(f"    {{{v.vr}u, {first}, {len(v.rows)}u, {C_TYPES3[v.type]}, {v.xc}, "
                     f"{_c_string(v.name)}}}, \\")
    lines += ["}", "", "#endif /* RNSFMU_MODEL_CONFIG3_H */", ""]
    return "\n".join(lines)
