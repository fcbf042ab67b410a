"""``modelDescription.xml`` and ``sources/buildDescription.xml`` of one FMU, FMI 2.0 or FMI 3.0
(``fmi_version``; the builder's one writer of both).

The two versions' documents share their frame (the root's attributes, the interfaces' capability flags, the units,
the Enumeration types, log categories, default experiment, the dependencies of ``<ModelStructure>`` from the same
CasADi sparsity) and differ in the elements: :class:`Face` holds what each version names differently (the
per-version element tables, FACES); the variables are FMI 2.0 ``<ScalarVariable>`` rows of the table or FMI 3.0
typed (array) variables of :mod:`variables3`.

Choices dictated by FMI 2.0 (section numbers of the 2.0.x specification):

* 2.2.7 causality/variability/initial: parameters are ``causality="parameter"``,
  ``variability`` fixed or tunable, ``initial="exact"`` with a start value;
  inputs have a start value and no ``initial`` attribute; outputs are
  ``initial="calculated"`` and therefore have no start value. Integer and
  Boolean variables cannot be continuous.
* 2.2.2 every unit used is declared in ``<UnitDefinitions>`` with its
  ``<BaseUnit>`` exponents (see units.py); a Real without unit is dimensionless.
* 2.2.8 ``<ModelStructure>``: ``<Outputs>`` lists every output; its
  ``dependencies`` are the Knowns at communication points (inputs; this FMU
  exposes no continuous states), taken from the CasADi structural Jacobian of
  ``output`` w.r.t. u. ``<InitialUnknowns>`` lists the outputs (initial =
  calculated); the Knowns in Initialization Mode are the inputs and the
  variables with ``initial="exact"`` (the parameters), taken from the sparsity
  of ``output(init(p), u, p, t)`` w.r.t. u and p.
* 2.2.3 an option parameter declared in ``spec.extra["enumerations"]`` (see
  codegen.enumerations) is an ``<Enumeration declaredType=...>`` variable with a
  ``<SimpleType>`` of its items in ``<TypeDefinitions>``; inside the FMU it is an
  Integer (FMI 2.0 sets and gets Enumerations with fmi2SetInteger/fmi2GetInteger),
  its min/max the first and last item, so the wrapper's range check is the item check.
* 2.2.1 ``generationDateAndTime``: when this FMU was generated (UTC, or the time of
  ``SOURCE_DATE_EPOCH`` when set, for reproducible archives). The date is not an
  input of the build: the GUID is a hash of the variables and the C code and
  ``build.sha256`` of the build's inputs, neither sees it; a cached build keeps
  the date of the build that made it (the last time its content changed).

Model Exchange (``spec.model_exchange``; FMI 2.0 section 3, one binary for both interfaces):

* ``<ModelExchange>`` before ``<CoSimulation>`` (the schema's order), the same modelIdentifier;
  ``numberOfEventIndicators="0"``;
* the continuous states are outputs (``spec.state_variables``); each has a local
  ``der(<state>)`` (``derivative`` = the state's index), after every other variable
  (codegen.derivative_rows);
* one ``<ModelStructure>`` serves both interfaces: the Knowns of ``<Outputs>`` and
  ``<Derivatives>`` are the inputs and the continuous states (FMI 2.0 section 2.2.8), from
  the sparsity of ``output`` and ``derivatives`` w.r.t. u and x_c (an output that is a state
  depends on itself); the discrete states x_d are internal, no Known. ``<InitialUnknowns>``
  lists the outputs (states among them) and the derivatives, with dependencies on the inputs
  and the parameters through ``x = init(p)``.

``build_description`` writes ``sources/buildDescription.xml`` (the FMI 3.0 layout,
which FMI 2.0.4 adopts for FMI 2.0 source FMUs; checked against fmpy's copy of
fmi3BuildDescription.xsd in the tests): one BuildConfiguration (no platform: every
platform's), its C99 SourceFileSet with the prefix macro, and the C math library as a
``<Library name="m" external="true"/>`` (math_library), so that a build generated from
the XML links libm (tests/test_build_description.py builds every FMU so with CMake).

FMI 3.0 (``fmi_version=3``; the variables of variables3.variables3, arrays or, with ``scalar``, scalars): value
reference 0 is ``time``; Float64/Int32/Boolean/Enumeration elements with their attributes (``<Dimension>`` for an
array; start values of an array's elements in one ``start``); an Enumeration's type is an ``<EnumerationType>``;
``<ModelStructure>`` lists ``<Output>``, ``<ContinuousStateDerivative>`` and ``<InitialUnknown>`` with value
references (an array depends on the union of its elements' dependencies); the interfaces also provide adjoint
derivatives (codegen.adjoint_functions); no ``<SourceFiles>`` (buildDescription.xml lists them); co-simulation
without event mode (``hasEventMode="false"``), no clocks, no event indicators.
"""
from __future__ import annotations

import datetime
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import casadi as ca

from .codegen import TIME_VR, Row, SpecError, derivative_rows, enumerations, state_rows
from .spec import FmuSpec
from .units import base_unit_attributes
from .variables3 import states3, variables3, vr_of_rows

LOG_CATEGORIES = {
    "logStatusError": "Errors: a call refused or a model failure, with the reason",
    "logStatusWarning": "Warnings",
    "logCalls": "Every FMI function call",
}
# stepSize: also the step a fixed-step explicit Model Exchange solver can take. Explicit Euler on the ME plants
# with their default parameters (u, p at their start values, 6 s): the planar and flexible-base plants stay finite
# at every step up to 12 ms; the Panda plant's stiff contact makes Euler go non-finite from 3 ms (at 4.4 s; at
# 12 ms, a checker's stop time / 500, at 0.34 s) and stay finite to 2.8 ms: 1 ms is a safe step for it
# (tests/test_model_exchange_step.py runs it so through fmpy's Euler).
DEFAULT_EXPERIMENT = {"startTime": "0", "stopTime": "6", "stepSize": "0.001"}


def number_text(x, typ: str) -> str:
    """A value as the XML attribute (and the documentation) writes it; ``typ`` an FMI 2.0 or 3.0 type name."""
    if typ in ("Integer", "Int32", "Enumeration"):
        return str(int(x))
    if typ == "Boolean":
        return "true" if x else "false"
    return repr(float(x))


def default_experiment(spec: FmuSpec) -> dict[str, str]:
    """``<DefaultExperiment>``'s attributes: DEFAULT_EXPERIMENT, with the spec's ``extra["default_experiment"]``."""
    exp = dict(DEFAULT_EXPERIMENT)
    exp.update({k: str(v) for k, v in (spec.extra or {}).get("default_experiment", {}).items()})
    return exp


def _deps(sp: ca.Sparsity, offset: int) -> dict[int, set[int]]:
    """row -> set of 1-based ScalarVariable indices (column + offset + 1)."""
    out: dict[int, set[int]] = {}
    rows, cols = sp.get_triplet()
    for r, c in zip(rows, cols):
        out.setdefault(r, set()).add(c + offset + 1)
    return out


def dependencies(spec: FmuSpec) -> tuple[dict[int, set[int]], dict[int, set[int]]]:
    """(Outputs, InitialUnknowns) dependencies: output index -> ScalarVariable indices."""
    np_, nu = len(spec.parameters), len(spec.inputs)
    out = spec.output
    run = _deps(out.sparsity_jac(1, 0), np_) if nu else {}
    u = ca.MX.sym("u", nu)
    p = ca.MX.sym("p", np_)
    t = ca.MX.sym("t")
    y0 = ca.Function("y0", [u, p, t], [out(spec.init(p), u, p, t)])
    init: dict[int, set[int]] = {}
    for sp, offset in ((y0.sparsity_jac(0, 0), np_), (y0.sparsity_jac(1, 0), 0)):
        if sp.size2() == 0:
            continue
        for r, s in _deps(sp, offset).items():
            init.setdefault(r, set()).update(s)
    return run, init


def me_dependencies(spec: FmuSpec, table: list[Row]) -> tuple[dict, dict, dict, dict]:
    """Model Exchange: (Outputs, Derivatives, InitialUnknowns of outputs, of derivatives) dependencies,
    each {index in y or x_c -> 1-based ScalarVariable indices}. Knowns: u and x_c (x_c[i] is the
    variable of spec.state_variables[i]); in initialization, u and p through x = init(p)."""
    np_, nu, nx, nxc = len(spec.parameters), len(spec.inputs), spec.n_states, spec.n_cstates
    state_index = [r.vr + 1 for r in state_rows(spec, table)]
    x, u, p, t = ca.MX.sym("x", nx), ca.MX.sym("u", nu), ca.MX.sym("p", np_), ca.MX.sym("t")
    xdot = (lambda xx: spec.derivatives(xx, u, p, t)) if spec.derivatives is not None else (lambda xx: ca.MX(0, 1))
    y = spec.output(x, u, p, t)

    def deps(e, knowns) -> dict[int, set[int]]:
        out: dict[int, set[int]] = {}
        for var, cols in knowns:
            if var.numel() == 0 or e.numel() == 0:
                continue
            sp = ca.jacobian_sparsity(e, var)
            rows, cs = sp.get_triplet()
            for r, c in zip(rows, cs):
                if c < len(cols):
                    out.setdefault(r, set()).add(cols[c])
        return out

    run_knowns = [(x, state_index), (u, [np_ + k + 1 for k in range(nu)])]
    x0 = spec.init(p)
    init_knowns = [(u, [np_ + k + 1 for k in range(nu)]), (p, [k + 1 for k in range(np_)])]
    return (deps(y, run_knowns), deps(xdot(x), run_knowns),
            deps(spec.output(x0, u, p, t), init_knowns), deps(xdot(x0), init_knowns))


def generation_date(now: datetime.datetime | None = None) -> str:
    """xs:dateTime of now in UTC, seconds resolution; SOURCE_DATE_EPOCH (an integer) wins when set."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH", "").strip()
    if now is None and epoch:
        try:
            now = datetime.datetime.fromtimestamp(int(epoch), datetime.timezone.utc)
        except (ValueError, OverflowError, OSError):
            raise ValueError(f"SOURCE_DATE_EPOCH = {epoch!r} is not a Unix time in seconds") from None
    now = now or datetime.datetime.now(datetime.timezone.utc)
    return now.astimezone(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


# ------------------------------------------------------------------ what each version names differently

# The capability flags of the interfaces (after modelIdentifier), FMI 2.0: the last five alike in both interfaces.
_FMI2_COMMON = {
    "canBeInstantiatedOnlyOncePerProcess": "false",
    "canNotUseMemoryManagementFunctions": "false",
    "canGetAndSetFMUstate": "true",
    "canSerializeFMUstate": "true",
    "providesDirectionalDerivative": "true",
}
_FMI2_ME = {"needsExecutionTool": "false",
            "completedIntegratorStepNotNeeded": "true",   # fmi2CompletedIntegratorStep does nothing
            **_FMI2_COMMON}
_FMI2_CS = {"needsExecutionTool": "false",
            "canHandleVariableCommunicationStepSize": "true",
            "canInterpolateInputs": "false",        # fmi2SetRealInputDerivatives -> fmi2Error
            "maxOutputDerivativeOrder": "0",        # fmi2GetRealOutputDerivatives -> fmi2Error
            "canRunAsynchronuously": "false",       # (sic, FMI 2.0 spelling)
            **_FMI2_COMMON}
# FMI 3.0: the first seven alike.
_FMI3_COMMON = {
    "needsExecutionTool": "false",
    "canBeInstantiatedOnlyOncePerProcess": "false",
    "canGetAndSetFMUState": "true",
    "canSerializeFMUState": "true",
    "providesDirectionalDerivatives": "true",
    "providesAdjointDerivatives": "true",
    "providesPerElementDependencies": "false",
}
_FMI3_ME = {**_FMI3_COMMON,
            "needsCompletedIntegratorStep": "false",  # fmi3CompletedIntegratorStep does nothing
            "providesEvaluateDiscreteStates": "false"}
_FMI3_CS = {**_FMI3_COMMON,
            "maxOutputDerivativeOrder": "0",          # fmi3GetOutputDerivatives -> fmi3Error
            "providesIntermediateUpdate": "false",
            "mightReturnEarlyFromDoStep": "false",
            "canReturnEarlyAfterIntermediateUpdate": "false",
            "canHandleVariableCommunicationStepSize": "true",
            "hasEventMode": "false",                  # eventModeUsed = true is refused at instantiation
            "providesEvaluateDiscreteStates": "false"}


@dataclass(frozen=True)
class Face:
    """What one FMI version names differently in modelDescription.xml and buildDescription.xml."""
    version: int
    token: str                 # the root attribute of the GUID / instantiation token
    interfaces: tuple          # (element, capability flags): ModelExchange (when the spec offers it), CoSimulation
    source_files: bool         # the interfaces list <SourceFiles> (FMI 2.0; FMI 3.0: buildDescription.xml only)
    enumeration_type: tuple    # the element path of an Enumeration's type in <TypeDefinitions>
    structure: tuple           # (container or None, element) of the outputs, the derivatives, the initial unknowns
    reference: str             # how a <ModelStructure> element names its variable
    prefix_macro: str          # the preprocessor definition that makes several source FMUs link together
    prefix_section: str        # the standard's section of that macro

    @property
    def name(self) -> str:
        return f"FMI {self.version}.0"


FACES = {
    2: Face(2, "guid", (("ModelExchange", _FMI2_ME), ("CoSimulation", _FMI2_CS)), True,
            ("SimpleType", "Enumeration"),
            (("Outputs", "Unknown"), ("Derivatives", "Unknown"), ("InitialUnknowns", "Unknown")), "index",
            "FMI2_FUNCTION_PREFIX", "2.1.1"),
    3: Face(3, "instantiationToken", (("ModelExchange", _FMI3_ME), ("CoSimulation", _FMI3_CS)), False,
            ("EnumerationType",),
            ((None, "Output"), (None, "ContinuousStateDerivative"), (None, "InitialUnknown")), "valueReference",
            "FMI3_FUNCTION_PREFIX", "2.2.1"),
}


def face(fmi_version: int) -> Face:
    try:
        return FACES[fmi_version]
    except KeyError:
        raise ValueError(f"FMI version {fmi_version!r}: 2 or 3") from None


# ------------------------------------------------------------------ modelDescription.xml

def _initial(kind: str) -> dict[str, str]:
    """2.2.7 / FMI 3.0 2.4.7.5: parameters are exact, outputs calculated, inputs have no ``initial``."""
    return {"parameter": {"initial": "exact"}, "output": {"initial": "calculated"}}.get(kind, {})


def _range(var, typ: str, enum) -> dict[str, str]:
    """min/max of a variable of type ``typ``: an Enumeration's first and last item; none on a Boolean."""
    if enum is not None:
        return {"min": str(enum.min), "max": str(enum.max)}
    if typ == "Boolean":
        return {}
    out = {}
    if var.min is not None:
        out["min"] = number_text(var.min, typ)
    if var.max is not None:
        out["max"] = number_text(var.max, typ)
    return out


def _variables2(mv: ET.Element, spec: FmuSpec, table: list[Row], ders: list[Row], enums) -> tuple[list, list]:
    """FMI 2.0 ``<ScalarVariable>`` rows of the table, then the der() ones; (outputs, derivatives) as
    (index, rows) for ``<ModelStructure>``."""
    for r in table:
        v = r.var
        sv = ET.SubElement(mv, "ScalarVariable", {"name": v.name, "valueReference": str(r.vr),
                                                  "description": v.description, "causality": r.kind,
                                                  "variability": r.variability, **_initial(r.kind)})
        e = enums.get(v.name)
        t_attrs = {"declaredType": e.type_name} if e else {}   # 2.2.3: declaredType first
        if r.kind != "output":
            t_attrs["start"] = number_text(v.start, v.type)
        if v.type == "Real" and v.unit:
            t_attrs["unit"] = v.unit
        t_attrs.update(_range(v, v.type, e))
        ET.SubElement(sv, "Enumeration" if e else v.type, t_attrs)
    states = {r.var.name: r.vr + 1 for r in table if r.var.name in spec.state_variables}
    for r, name in zip(ders, spec.state_variables):
        sv = ET.SubElement(mv, "ScalarVariable", {"name": r.var.name, "valueReference": str(r.vr),
                                                  "description": r.var.description, "causality": "local",
                                                  "variability": "continuous", "initial": "calculated"})
        ET.SubElement(sv, "Real", {"unit": r.var.unit, "derivative": str(states[name])})
    return ([(r.vr + 1, [r]) for r in table if r.kind == "output"], [(r.vr + 1, [r]) for r in ders])


def _variables3(mv: ET.Element, vars3: list, ders: list, enums) -> tuple[list, list]:
    """FMI 3.0 ``time``, the variables of variables3.variables3, then the der() ones; (outputs, derivatives) as
    (value reference, rows) for ``<ModelStructure>``."""
    ET.SubElement(mv, "Float64", {"name": "time", "valueReference": str(TIME_VR),
                                  "description": "simulation time", "causality": "independent",
                                  "variability": "continuous", "unit": "s"})
    for v in vars3:
        r0 = v.rows[0]
        e = enums.get(v.name) if v.type == "Enumeration" else None
        a = {"name": v.name, "valueReference": str(v.vr), "description": v.description,
             "causality": v.kind, "variability": r0.variability}
        if e:
            a["declaredType"] = e.type_name
        a.update(_initial(v.kind))
        if v.type == "Float64" and r0.var.unit:
            a["unit"] = r0.var.unit
        a.update(_range(r0.var, v.type, e))
        if v.kind != "output":
            a["start"] = " ".join(number_text(r.var.start, v.type) for r in v.rows)
        el = ET.SubElement(mv, v.type, a)
        if v.array:
            ET.SubElement(el, "Dimension", {"start": str(len(v.rows))})
    for d in ders:
        a = {"name": d.name, "valueReference": str(d.vr), "description": d.description, "causality": "local",
             "variability": "continuous", "derivative": str(d.der_of.vr)}
        if d.rows[0].var.unit:
            a["unit"] = d.rows[0].var.unit
        el = ET.SubElement(mv, "Float64", a)
        if d.array:
            ET.SubElement(el, "Dimension", {"start": str(d.count)})
    return [(v.vr, v.rows) for v in vars3 if v.kind == "output"], [(d.vr, d.rows) for d in ders]


def _model_structure(root: ET.Element, f: Face, spec: FmuSpec, table: list[Row], outs: list, ders: list,
                     to) -> None:
    """``<ModelStructure>`` of ``outs`` and ``ders`` ((reference, rows) each); ``to``: a 1-based FMI 2.0 index
    (what dependencies and me_dependencies give) -> the version's reference."""
    if spec.model_exchange:
        run, drun, init, dinit = me_dependencies(spec, table)
    else:
        (run, init), drun, dinit = dependencies(spec), {}, {}

    def text(deps, rows) -> str:   # an FMI 3.0 array depends on the union of its elements' dependencies
        return " ".join(map(str, sorted({to(i) for r in rows for i in deps.get(r.index, ())})))

    ms = ET.SubElement(root, "ModelStructure")
    groups = ([(o, run) for o in outs], [(d, drun) for d in ders],
              [(o, init) for o in outs] + [(d, dinit) for d in ders])
    for (container, element), entries in zip(f.structure, groups):
        if not entries:
            continue
        parent = ET.SubElement(ms, container) if container else ms
        for (ref, rows), deps in entries:
            ET.SubElement(parent, element, {f.reference: str(ref), "dependencies": text(deps, rows)})


def _xml(root: ET.Element) -> str:
    ET.indent(root, space="  ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def model_description(spec: FmuSpec, table: list[Row], token: str, source_files=(),
                      generation_date_and_time: str | None = None, fmi_version: int = 2,
                      scalar: bool = False) -> str:
    """The XML text of ``modelDescription.xml`` of FMI ``fmi_version`` (2 or 3). ``token``: the GUID (FMI 2.0) or
    instantiation token (3.0); ``source_files``: FMI 2.0's ``<SourceFiles>``; ``generation_date_and_time``
    (xs:dateTime) is written when given; ``scalar``: FMI 3.0 with scalar variables only (variables3)."""
    f = face(fmi_version)
    mid = spec.model_identifier
    me = spec.model_exchange
    attrs = {"fmiVersion": f"{fmi_version}.0", "modelName": mid, f.token: token,
             "description": spec.description or mid, "generationTool": "rnsfmu"}
    if generation_date_and_time:
        attrs["generationDateAndTime"] = generation_date_and_time
    attrs["variableNamingConvention"] = "structured"
    if me and fmi_version == 2:
        attrs["numberOfEventIndicators"] = "0"
    root = ET.Element("fmiModelDescription", attrs)
    for element, flags in f.interfaces:
        if element == "ModelExchange" and not me:
            continue
        el = ET.SubElement(root, element, {"modelIdentifier": mid, **flags})
        if f.source_files:      # FMI 2.0 section 2.2 / 4.3.1
            files = ET.SubElement(el, "SourceFiles")
            for name in source_files:
                ET.SubElement(files, "File", {"name": name})

    if fmi_version == 2:
        ders = derivative_rows(spec, table)
        der_rows, extra_units = ders, set()
    else:
        vars3 = variables3(spec, table, scalar)
        ders = states3(spec, table, vars3)
        der_rows, extra_units = [r for d in ders for r in d.rows], {"s"}   # "s": the unit of time
    for r in table:
        if r.var.type != "Real" and r.var.unit not in ("", "1"):
            raise SpecError(f"{r.var.name}: only Real variables have a unit in {f.name} "
                            f"(got {r.var.unit!r} on a {r.var.type})")
    units = sorted({r.var.unit for r in table + der_rows if r.var.type == "Real" and r.var.unit} | extra_units)
    if units:
        ud = ET.SubElement(root, "UnitDefinitions")
        for unit in units:
            ET.SubElement(ET.SubElement(ud, "Unit", {"name": unit}), "BaseUnit", base_unit_attributes(unit))
    enums = enumerations(spec)
    if enums:
        td = ET.SubElement(root, "TypeDefinitions")
        for type_name, items, description in sorted({(e.type_name, e.items, e.description)
                                                      for e in enums.values()}):
            parent = td
            for k, tag in enumerate(f.enumeration_type):   # FMI 2.0: SimpleType/Enumeration, 3.0: EnumerationType
                parent = ET.SubElement(parent, tag, ({"name": type_name, "description": description}
                                                     if description else {"name": type_name}) if k == 0 else {})
            for name, value, text in items:
                ET.SubElement(parent, "Item", {"name": name, "value": str(value), "description": text}
                              if text else {"name": name, "value": str(value)})
    lc = ET.SubElement(root, "LogCategories")
    for name, text in LOG_CATEGORIES.items():
        ET.SubElement(lc, "Category", {"name": name, "description": text})
    ET.SubElement(root, "DefaultExperiment", default_experiment(spec))

    mv = ET.SubElement(root, "ModelVariables")
    if fmi_version == 2:
        outs, der_refs = _variables2(mv, spec, table, ders, enums)
        _model_structure(root, f, spec, table, outs, der_refs, lambda i: i)
    else:
        outs, der_refs = _variables3(mv, vars3, ders, enums)
        to3 = vr_of_rows(vars3)
        _model_structure(root, f, spec, table, outs, der_refs, lambda i: to3[i - 1])
    return _xml(root)


# ------------------------------------------------------------------ buildDescription.xml

def math_library(build_configuration: ET.Element) -> ET.Element:
    """The ``<Library>`` of the C math library (FMI 3.0 section 2.5, FMU Distribution, directory sources;
    fmi3BuildDescription.xsd: name, version, external, description; "an importer of the FMU has to link
    every library of the matching BuildConfiguration"): ``name="m"`` (the linker's ``-lm``, libm),
    ``external="true"``: provided by the environment, not shipped in binaries/. The CasADi code calls sqrt,
    sin, cos, ceil ... of <math.h>; a shared library linked without it has no ``NEEDED libm`` on Linux and
    fails to load in a program that is not linked with -lm."""
    return ET.SubElement(build_configuration, "Library", {
        "name": "m", "external": "true",
        "description": "the C math library of <math.h> (sqrt, sin, cos, ceil, ...): link with -lm (gcc, clang, "
                       "zig cc; on macOS it is part of libSystem, with MSVC part of the C runtime, where "
                       "there is no m library to add)"})


def build_description(spec: FmuSpec, source_files: list[str], fmi_version: int = 2) -> str:
    """``sources/buildDescription.xml``: one BuildConfiguration, the C99 files and the prefix macro of FMI
    ``fmi_version``."""
    f = face(fmi_version)
    mid = spec.model_identifier
    fmi = f"fmi{fmi_version}"
    root = ET.Element("fmiBuildDescription", {"fmiVersion": "3.0"})
    bc = ET.SubElement(root, "BuildConfiguration", {
        "modelIdentifier": mid,
        "description": (f"The {f.name} co-simulation and Model Exchange FMU" if spec.model_exchange else
                        f"The {f.name} co-simulation FMU") + " from its C sources (no platform-specific code; "
                       "links the C math library, see Library)"})
    fs = ET.SubElement(bc, "SourceFileSet", {"language": "C99"})
    for name in source_files:
        ET.SubElement(fs, "SourceFile", {"name": name})
    ET.SubElement(fs, "PreprocessorDefinition", {
        "name": f.prefix_macro, "value": f"{mid}_", "optional": "true",
        "description": "define it when the FMU is compiled into a static library or an executable with other "
                       f"FMUs ({f.name} section {f.prefix_section}): every {fmi} function becomes {mid}_{fmi}...; "
                       f"leave it undefined for a shared library, which exports the plain {fmi} names"})
    math_library(bc)
    return _xml(root)
