"""Run an ``.ssp`` on fmpy's FMU2Slave with a fixed communication step (Gauss-Seidel or Jacobi).

fmpy's own ``simulate_ssp`` ignores the parameter bindings, starts every input at 0 and steps
all components from the previous step's outputs; this runner:

1. reads and checks the archive (:func:`load`): ``SystemStructure.ssd`` and every ``.ssv`` is
   well-formed and valid against the SSP 1.0 XSDs; every component's FMU is in the archive;
   every connector names a variable of the FMU of the same causality, type and unit; every
   connection joins an output to an input of the same type and unit (unit definitions
   compared by their SI base-unit signature); a connection's ``ssc:LinearTransformation`` (the input gets
   factor * output + offset) is applied, a mapping transformation refused; every FMU input is connected exactly
   once;
   every bound parameter exists in the FMU as a parameter with the same type (and unit);
   the step size is > 0 and divides the stop time;
2. instantiates each FMU (``fmpy.fmi2.FMU2Slave`` on its extracted binaries, resources and model
   description: ``needed_to_run``), sets the parameters of its bindings, enters and exits initialisation
   mode, then propagates the outputs to the inputs in data-flow order (so the first controller output
   already uses the plant's initial outputs);
3. steps with the fixed step h, at t_k = t_0 + k h, k = 0 .. N:

   * ``gauss-seidel``: the outputs of the components without direct feedthrough are read;
     then, in data-flow order (a topological order of the feedthrough dependencies of each
     FMU's ModelStructure), each component's inputs are set from the outputs at t_k and its
     outputs read again if they depend on its inputs; then every component steps [t_k, t_k + h];
   * ``jacobi``: every component's outputs are read, then every input is set from them (a
     direct-feedthrough output thus lags its inputs by one step), then every component steps.

   Row k records every output at t_k computed from the inputs at t_k, and every input as set
   at t_k (the value held over [t_k, t_k+1]); at t_N the inputs are set but nothing steps.

   The loop calls each FMU's own fmi2GetReal / fmi2SetReal / fmi2DoStep (``instance.RawCalls``: none of fmpy's
   work per call), gathers each component's inputs by one index array and records the rows into blocks; it runs
   in C (``native``: compiled once with the system's C compiler and cached) unless there is no compiler (or
   ``loop="python"``), then in Python: the same calls in the same order, the same bits.

Any FMI call that returns fmi2Error/fmi2Fatal raises :class:`SSPRunError` naming the component,
the call, the time and the FMU's log messages; the rows up to the failure are attached
(``.partial``), never returned as a result.
"""
from __future__ import annotations

import ctypes
import math
import shutil
import tempfile
import time as _time
import zipfile
from collections import namedtuple
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import archive, native, sspxml
from .instance import FmuInstance, address
from .sspxml import NS, SSD_NAME, SSPError, where

ALGORITHMS = ("gauss-seidel", "jacobi")
# the mapping transformations of SSP 1.0 (SystemStructureCommon) a connection may carry: refused by ``load`` (the
# connections are Real); ssc:LinearTransformation is applied
MAPPINGS = ("BooleanMappingTransformation", "IntegerMappingTransformation", "EnumerationMappingTransformation")
STATUS = {0: "fmi2OK", 1: "fmi2Warning", 2: "fmi2Discard", 3: "fmi2Error", 4: "fmi2Fatal", 5: "fmi2Pending"}
REL_TOL = 1e-9
MAX_STEPS = 2_000_000       # communication steps of one run (one recorded row each)
MAX_COMPONENTS = 64         # components of one system (the studies have 3 or 4); each extracts its own FMU


class SSPRunError(RuntimeError):
    """An FMU failed during the run; ``.component``, ``.time``, ``.step`` and the rows before (``.partial``)."""

    def __init__(self, message, component=None, time=None, step=None, partial=None):
        super().__init__(message)
        self.component, self.time, self.step, self.partial = component, time, step, partial


@dataclass
class Binding:
    name: str
    type: str
    value: object
    unit: str | None
    origin: str                     # 'resources/plant.ssv: <Parameter name=...> (line n)'


@dataclass
class ComponentInfo:
    name: str
    source: str
    model_description: object
    variables: dict
    parameters: list[Binding] = field(default_factory=list)
    line: int = 0
    unzipdir: Path | None = None    # where load() extracted the FMU


@dataclass
class SystemInfo:
    """What :func:`load` found in an archive and checked."""
    path: Path
    name: str
    components: list[ComponentInfo]
    connections: list[tuple[str, str, str, str]]
    start_time: float
    stop_time: float | None
    step_size: float | None
    order: list[str]                # data-flow order
    # (component, input) -> (factor, offset) of the connection's ssc:LinearTransformation: the input gets
    # factor * output + offset
    transforms: dict = field(default_factory=dict)


@dataclass
class RawResult:
    time: np.ndarray
    columns: list[str]
    data: np.ndarray
    parameters: dict
    algorithm: str
    wall_time: float = 0.0
    models: dict = field(default_factory=dict)     # component -> FMU model identifier
    loop: str = ""                                 # the stepping loop that ran: "c" or "python" (runner.simulate)

    @property
    def steps_per_second(self) -> float:
        return (len(self.time) - 1) / self.wall_time if self.wall_time > 0 else float("nan")


# --------------------------------------------------------------------------- loading and checking

def _read_member(z: zipfile.ZipFile, name: str, path: Path, referrer: str) -> bytes:
    try:
        info = z.getinfo(name)
    except KeyError:
        raise SSPError(f"{path}: {referrer} refers to {name!r}, which is not in the archive "
                       f"(members: {', '.join(z.namelist()[:20])})") from None
    return archive.read(z, info, path.name)


def _typed_value(typ: str, text: str):
    if typ == "Real":
        return float(text)
    if typ == "Integer":
        return int(text)
    if typ == "Boolean":
        return text.strip() in ("true", "1")
    return text


def _parameter_set(data: bytes, name: str) -> list[tuple[str, str, object, str | None, int]]:
    tree = sspxml.parse(data, name, "ssv")
    out = []
    for p in tree.getroot().iterfind("ssv:Parameters/ssv:Parameter", NS):
        for typ in ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary"):
            te = p.find(f"ssv:{typ}", NS)
            if te is not None:
                try:
                    value = _typed_value(typ, te.get("value"))
                except (TypeError, ValueError):
                    raise SSPError(f"{where(name, p)}: {typ} value {te.get('value')!r} is not valid") from None
                out.append((p.get("name"), typ, value, te.get("unit"), p.sourceline))
                break
    return out


def _check_range(v, value, what: str) -> None:
    """The bound value within the FMU variable's declared min/max (what the FMU enforces too)."""
    if sspxml.value_type(v) not in ("Real", "Integer"):
        return
    x = float(value)
    if not math.isfinite(x):
        raise SSPError(f"{what} = {value!r} is not finite")
    lo = float(v.min) if v.min is not None else -math.inf
    hi = float(v.max) if v.max is not None else math.inf
    if not lo <= x <= hi:
        raise SSPError(f"{what} = {value!r} is outside the range [{v.min if v.min is not None else '-inf'}, "
                       f"{v.max if v.max is not None else 'inf'}] the FMU declares")


_INERTIA_KEYS = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")


def _check_inertias(info: ComponentInfo) -> None:
    """The inertias a component's parameter sets give (parameters ``BODY.ixx`` .. ``BODY.izz``, the FMUs' names
    of a body's inertia about its CoM): the rule ``--set`` applies (``plant.description.inertia_problem``),
    applied to the values the FMU would run with (its start values, then the bindings in order)."""
    from ..plant.description import inertia_problem
    values, origin = {}, {}
    for v in info.model_description.modelVariables:
        if v.causality == "parameter" and v.type == "Real" and v.start is not None:
            try:
                values[v.name] = float(v.start)
            except ValueError:
                pass
    for b in info.parameters:
        if b.type == "Real":
            values[b.name], origin[b.name] = float(b.value), b.origin
    bodies = sorted({n[:-len(".ixx")] for n in values if n.endswith(".ixx")})
    for body in bodies:
        names = [f"{body}.{k}" for k in _INERTIA_KEYS]
        if not all(n in values for n in names) or not any(n in origin for n in names):
            continue                     # not a full inertia, or none of it bound: the FMU's own defaults
        ii = dict(zip(_INERTIA_KEYS, (values[n] for n in names)))
        why = inertia_problem([[ii["ixx"], ii["ixy"], ii["ixz"]], [ii["ixy"], ii["iyy"], ii["iyz"]],
                               [ii["ixz"], ii["iyz"], ii["izz"]]])
        if why:
            where_ = next(origin[n] for n in names if n in origin)
            raise SSPError(f"{where_}: {info.name}.{body}.i**: {why}; refused (as --set refuses it)")


def _units_equal(u1, u2, defs: dict) -> bool:
    if (u1 or "") == (u2 or ""):
        return True
    sig = []
    for u in (u1, u2):
        if not u:
            sig.append(None)
        elif u in defs:
            sig.append(defs[u])
        else:
            try:
                sig.append(sspxml.unit_signature(u))
            except ValueError:
                return False
    return sig[0] == sig[1]


def feedthrough(md) -> bool:
    """True when some output depends on some input (ModelStructure; no dependencies attribute = all)."""
    inputs = {v.name for v in md.modelVariables if v.causality == "input"}
    if not inputs:
        return False
    for o in md.outputs:
        if o.dependencies is None or any(d.name in inputs for d in o.dependencies):
            return True
    return False


_Component = namedtuple("_Component", "name source connectors bindings")   # an ssd:Component of the (valid) SSD
_Connector = namedtuple("_Connector", "name kind")


def needed_to_run(member: str) -> bool:
    """Whether an FMU's member is extracted for a run: its modelDescription.xml, ``binaries/`` (the shared library
    and what it loads) and ``resources/`` (the fmuResourceLocation it is given); not ``sources/``,
    ``documentation/`` nor the icon, which no co-simulation import reads (the whole FMU is vetted all the same)."""
    return member == "modelDescription.xml" or member.startswith(("binaries/", "resources/"))


def load(path, extract_dir, extra=None) -> SystemInfo:
    """Check the archive ``path`` (see the module docstring) and extract its FMUs into ``extract_dir``.

    ``extra``: {component: [(label, .ssv bytes), ...]}, parameter sets applied after the archive's own bindings
    (a later value of a parameter wins, as with several ParameterBindings), checked the same way."""
    from fmpy import read_model_description
    path = Path(path)
    if not path.is_file():
        raise SSPError(f"{path}: no such file")
    try:
        z = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError):
        raise SSPError(f"{path}: not a zip archive (an .ssp is a zip with {SSD_NAME} at its root)") from None
    with z:
        archive.vet(z, path.name)                     # nothing is read or written before every member passed
        fname = f"{path.name}/{SSD_NAME}"
        ssd_data = _read_member(z, SSD_NAME, path, "the SSP standard")
        archive.no_doctype(ssd_data, fname)
        tree = sspxml.parse(ssd_data, fname, "ssd")
        root = tree.getroot()
        n_comp = len(root.findall("ssd:System/ssd:Elements/ssd:Component", NS))
        if n_comp > MAX_COMPONENTS:
            raise SSPError(f"{fname}: {n_comp} components, more than the {MAX_COMPONENTS} a system may have "
                           f"(each extracts and loads its own FMU); refused")
        if root.find("ssd:System/ssd:Elements/ssd:System", NS) is not None:
            raise SSPError(f"{where(fname, root.find('ssd:System/ssd:Elements/ssd:System', NS))}: nested systems "
                           f"are not supported")
        sdr = root.find("ssd:System/ssd:Elements/ssd:SignalDictionaryReference", NS)
        if sdr is not None:
            raise SSPError(f"{where(fname, sdr)}: SignalDictionaryReference elements are not supported")
        # every referenced .ssv must exist and be valid
        ssvs = {}
        for pb in root.iterfind(".//ssd:ParameterBinding", NS):
            src = pb.get("source")
            if src is None:
                raise SSPError(f"{where(fname, pb)}: only ParameterBindings with a source (.ssv) are supported")
            if pb.get("prefix"):
                raise SSPError(f"{where(fname, pb)}: ParameterBinding prefix is not supported")
            if pb.find("ssd:ParameterMapping", NS) is not None:
                raise SSPError(f"{where(fname, pb)}: ParameterMapping is not supported")
            ssv_data = _read_member(z, src, path, where(fname, pb))
            archive.no_doctype(ssv_data, f"{path.name}/{src}")
            ssvs[src] = _parameter_set(ssv_data, f"{path.name}/{src}")
        units = sspxml.unit_definitions(tree)
        ctypes_ = sspxml.connector_types(tree)
        start, stop, step = sspxml.default_experiment(tree, fname)
        comp_el = {}
        elements = root.findall("ssd:System/ssd:Elements/ssd:Component", NS)
        for c in elements:
            archive.check_component_name(c.get("name"), where(fname, c))
            if c.get("name") in comp_el:
                raise SSPError(f"{where(fname, c)}: duplicate component name")
            comp_el[c.get("name")] = c
        extract_dir = Path(extract_dir)
        comps: list[ComponentInfo] = []
        extracted = 0
        for i, el in enumerate(elements):
            comp = _Component(el.get("name"), el.get("source"),
                              [_Connector(c.get("name"), c.get("kind"))
                               for c in el.iterfind("ssd:Connectors/ssd:Connector", NS)],
                              [b.get("source") for b in el.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS)])
            impl = el.get("implementation", "any")
            if impl == "ModelExchange":
                raise SSPError(f"{where(fname, el)}: implementation ModelExchange is not supported")
            data = _read_member(z, comp.source, path, where(fname, el))
            label = f"{path.name}/{comp.source}"
            with archive.vet_fmu(data, label) as fz:
                extracted += sum(m.file_size for m in fz.infolist())
                if extracted > archive.MAX_TOTAL_BYTES:     # one FMU reused by many components
                    raise SSPError(f"{where(fname, el)}: the components' FMUs extract to more than "
                                   f"{archive.MAX_TOTAL_BYTES:,} bytes in all; refused")
                # the folder is named by the component's position, never by a name from the archive
                unzipdir = archive.extract(fz, extract_dir / f"component{i}", label, keep=needed_to_run)
            try:
                md = read_model_description(str(unzipdir), validate=False)
            except Exception as e:  # noqa: BLE001
                raise SSPError(f"{where(fname, el)}: {comp.source} is not a readable FMU: {e}") from None
            if md.fmiVersion != "2.0" or md.coSimulation is None:
                raise SSPError(f"{where(fname, el)}: {comp.source} is not an FMI 2.0 co-simulation FMU")
            for kind in (md.coSimulation, md.modelExchange):   # the names of the binaries an importer loads
                if kind is not None:
                    archive.check_model_identifier(kind.modelIdentifier, f"{label}/modelDescription.xml")
            variables = {v.name: v for v in md.modelVariables}
            info = ComponentInfo(comp.name, comp.source, md, variables, line=el.sourceline, unzipdir=unzipdir)
            for con in comp.connectors:
                typ, unit, line = ctypes_[(comp.name, con.name)]
                loc = f"{fname}: <Connector name={con.name!r}> of component {comp.name!r} (line {line})"
                v = variables.get(con.name)
                if v is None:
                    raise SSPError(f"{loc}: the FMU {comp.source} has no variable {con.name!r}")
                if v.causality != con.kind:
                    raise SSPError(f"{loc}: kind {con.kind!r} but the FMU's variable is a {v.causality}")
                if typ is not None and typ != sspxml.value_type(v):
                    raise SSPError(f"{loc}: type {typ} but the FMU's variable is {v.type}")
                if unit is not None and unit not in units:
                    raise SSPError(f"{loc}: unit {unit!r} is not defined in ssd:Units")
                if typ == "Real" and not _units_equal(unit, v.unit, units):
                    raise SSPError(f"{loc}: unit {unit!r} but the FMU's variable has unit {v.unit!r}")
            bound = [(f"{path.name}/{src}", ssvs[src]) for src in comp.bindings]
            for label_, data_ in (extra or {}).get(comp.name, []):     # after the archive's: they win
                bound.append((label_, _parameter_set(data_, label_)))
            for src_label, pset in bound:
                for (pname, typ, value, unit, line) in pset:
                    origin = f"{src_label}: <Parameter name={pname!r}> (line {line})"
                    v = variables.get(pname)
                    if v is None:
                        raise SSPError(f"{origin}: component {comp.name!r} ({comp.source}) has no variable {pname!r}")
                    if v.causality not in ("parameter", "input"):
                        raise SSPError(f"{origin}: {pname!r} of component {comp.name!r} is a {v.causality}, "
                                       f"not a parameter")
                    if typ != sspxml.value_type(v):
                        raise SSPError(f"{origin}: type {typ} but {comp.name}.{pname} is {v.type}")
                    if typ == "Real" and unit is not None and not _units_equal(unit, v.unit, units):
                        raise SSPError(f"{origin}: unit {unit!r} but {comp.name}.{pname} has unit {v.unit!r}")
                    _check_range(v, value, f"{origin}: {comp.name}.{pname}")
                    info.parameters.append(Binding(pname, typ, value, unit, origin))
            _check_inertias(info)
            comps.append(info)
    unknown = set(extra or {}) - {c.name for c in comps}
    if unknown:
        raise SSPError(f"{path.name}: parameter sets for no component: {sorted(unknown)}; components: "
                       f"{', '.join(c.name for c in comps)}")
    by_name = {c.name: c for c in comps}
    declared = set(ctypes_)
    conns = []
    transforms: dict[tuple[str, str], tuple[float, float]] = {}
    incoming: dict[tuple[str, str], int] = {}
    for cel in root.iterfind("ssd:System/ssd:Connections/ssd:Connection", NS):
        a, ac, b, bc = (cel.get(k) for k in ("startElement", "startConnector", "endElement", "endConnector"))
        loc = where(fname, cel) + f" {a}.{ac} -> {b}.{bc}"
        if a is None or b is None:
            raise SSPError(f"{loc}: connections to the system's own connectors are not supported")
        for tr in MAPPINGS:
            if cel.find(f"ssc:{tr}", NS) is not None:
                # refused, not ignored: the value that would reach the input is not the one this runner passes
                raise SSPError(f"{loc}: the connection has an ssc:{tr}; this runner supports only "
                               f"ssc:LinearTransformation (its connections are Real)")
        lin = cel.find("ssc:LinearTransformation", NS)
        for e, cn, kind in ((a, ac, "output"), (b, bc, "input")):
            if e not in by_name:
                raise SSPError(f"{loc}: no component {e!r}")
            if (e, cn) not in declared:
                raise SSPError(f"{loc}: component {e!r} declares no connector {cn!r}")
            v = by_name[e].variables[cn]
            if v.causality != kind:
                raise SSPError(f"{loc}: {e}.{cn} is a {v.causality}, a connection must go from an output to an input")
        ta, ua, _ = ctypes_[(a, ac)]
        tb, ub, _ = ctypes_[(b, bc)]
        va, vb = by_name[a].variables[ac], by_name[b].variables[bc]
        if (ta or va.type) != (tb or vb.type) or va.type != vb.type:
            raise SSPError(f"{loc}: type mismatch ({ta or va.type} -> {tb or vb.type})")
        if va.type == "Real" and not _units_equal(ua if ua is not None else va.unit,
                                                  ub if ub is not None else vb.unit, units):
            raise SSPError(f"{loc}: unit mismatch ({ua or va.unit!r} -> {ub or vb.unit!r})")
        if va.type != "Real":
            raise SSPError(f"{loc}: only Real connections are supported")
        incoming[(b, bc)] = incoming.get((b, bc), 0) + 1
        if incoming[(b, bc)] > 1:
            raise SSPError(f"{loc}: input {b}.{bc} is connected more than once")
        if lin is not None:
            transforms[(b, bc)] = _linear_transformation(lin, loc)
        conns.append((a, ac, b, bc))
    for c in comps:
        for v in c.model_description.modelVariables:
            if v.causality == "input" and (c.name, v.name) not in incoming:
                raise SSPError(f"{fname}: input {c.name}.{v.name} (component {c.name!r}, line {c.line}) "
                               f"is not connected")
    order = _data_flow_order(comps, conns, fname)
    return SystemInfo(path, root.get("name"), comps, conns, start, stop, step, order, transforms)


def _linear_transformation(el, loc: str) -> tuple[float, float]:
    """(factor, offset) of an ssc:LinearTransformation (SSP 1.0: both optional, 1 and 0), finite."""
    out = []
    for key, default in (("factor", "1"), ("offset", "0")):
        text = el.get(key, default)
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not math.isfinite(v):
            raise SSPError(f"{loc}: ssc:LinearTransformation {key}={text!r} is not a finite number")
        out.append(v)
    return out[0], out[1]


def _data_flow_order(comps, conns, fname) -> list[str]:
    """Topological order: a feedthrough component comes before the components that read it."""
    names = [c.name for c in comps]
    ft = {c.name: feedthrough(c.model_description) for c in comps}
    after = {n: set() for n in names}          # b must come after a
    for a, _, b, _ in conns:
        if ft[a] and a != b:
            after[b].add(a)
        elif ft[a] and a == b:
            raise SSPError(f"{fname}: algebraic loop: {a} feeds its own feedthrough input")
    order, done = [], set()
    while len(order) < len(names):
        ready = [n for n in names if n not in done and after[n] <= done]
        if not ready:
            raise SSPError(f"{fname}: algebraic loop among the feedthrough components "
                           f"{sorted(set(names) - done)}")
        order.append(ready[0])
        done.add(ready[0])
    return order


def check_timing(info: SystemInfo, step, stop) -> tuple[float, float, int]:
    """(step, stop, N) with the SSD's values where not given; SSPError unless step > 0 divides stop - start."""
    src = f"{info.path.name}/{SSD_NAME}"
    h = info.step_size if step is None else step
    t_end = info.stop_time if stop is None else stop
    if h is None:
        raise SSPError(f"{src}: no step size (DefaultExperiment has no osp:FixedStepAlgorithm baseStepSize) "
                       f"and none given")
    if t_end is None:
        raise SSPError(f"{src}: no stop time (DefaultExperiment has no stopTime) and none given")
    h, t_end = float(h), float(t_end)
    if not (math.isfinite(h) and h > 0):
        raise SSPError(f"step size {h!r} s must be positive and finite")
    span = t_end - info.start_time
    if not (math.isfinite(span) and span > 0):
        raise SSPError(f"stop time {t_end!r} s must be after the start time {info.start_time!r} s")
    if span / h > MAX_STEPS:
        raise SSPError(f"{src}: {span:g} s at steps of {h:g} s is {span / h:.3g} communication steps, more than "
                       f"the {MAX_STEPS:,} a run may have (one result row each)")
    n = round(span / h)
    if n < 1 or abs(n * h - span) > REL_TOL * span:
        raise SSPError(f"step size {h!r} s does not divide the simulated span {span!r} s "
                       f"(ratio {span / h!r})")
    return h, t_end, n


# --------------------------------------------------------------------------- running

_KEEP_ALIVE: list = []     # every run's logger and callbacks, for the life of the process (see simulate)


class _Log:
    def __init__(self):
        self.messages = []

    def __call__(self, env, instance, status, category, message):
        self.messages.append(f"[{STATUS.get(status, status)}] {instance.decode(errors='replace')}: "
                             f"{message.decode(errors='replace')}")


class _Slave(FmuInstance):
    """One component's FMU instance (``instance.FmuInstance``) with its value-reference arrays, built once; after
    instantiation ``raw_calls`` (``FmuInstance.raw``) are the entry points of the stepping loop."""

    def __init__(self, info: ComponentInfo, unzipdir: str, log: _Log, callbacks):
        md = info.model_description
        super().__init__(md, unzipdir, info.name)
        self.info, self.log = info, log
        self.callbacks = callbacks
        self.outputs = [v for v in md.modelVariables if v.causality == "output"]
        self.inputs = [v for v in md.modelVariables if v.causality == "input"]
        bad = [v.name for v in self.outputs + self.inputs if v.type != "Real"]
        if bad:
            raise SSPError(f"component {info.name!r}: only Real inputs/outputs are supported ({bad})")
        self.feedthrough = feedthrough(md)
        self.vr_out = self.value_refs(v.name for v in self.outputs)
        self.vr_in = self.value_refs(v.name for v in self.inputs)
        self.n_out, self.n_in = len(self.outputs), len(self.inputs)
        self.raw_calls = None

    def fail(self, call, status, t=None, k=None, partial=None, extra=""):
        when = "" if t is None else f" at t = {t:.9g} s (step {k})"
        msgs = "\n  ".join(m for m in self.log.messages if f"] {self.name}:" in m) or "(no log message)"
        raise SSPRunError(f"component {self.name!r} ({self.info.source}): {call} returned "
                          f"{STATUS.get(status, status)}{when}{extra}\n  {msgs}", self.name, t, k, partial)

    def call(self, what, fn, *args):
        try:
            fn(*args)
        except Exception as e:  # fmpy raises FMICallException with .status
            self.fail(what, getattr(e, "status", 3))


class _NoProgress:
    def __init__(self, total, label):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, done):
        pass


class _Rows:
    """Recorded rows in blocks of ``BLOCK``: memory follows the run, not its announced length. The stepping loops
    fill the blocks of ``new_block`` themselves (and know how many rows they wrote); ``append`` adds one row."""
    BLOCK = 4096

    def __init__(self, width: int):
        self.width, self.blocks, self.n = width, [], 0

    def new_block(self) -> np.ndarray:
        self.blocks.append(np.empty((self.BLOCK, self.width)))
        return self.blocks[-1]

    def append(self, row: np.ndarray) -> None:
        i = self.n % self.BLOCK
        if i == 0:
            self.new_block()
        self.blocks[-1][i] = row
        self.n += 1

    def array(self, n: int | None = None) -> np.ndarray:
        """The first ``n`` rows (default: those appended)."""
        n = self.n if n is None else n
        if not self.blocks:
            return np.empty((0, self.width))
        return np.concatenate(self.blocks)[:n]


LOOPS = ("c", "python")


def simulate(path, algorithm="gauss-seidel", step=None, stop=None, progress=None, label=None,
             parameter_sets=None, loop=None) -> RawResult:
    """Run the archive ``path``; see the module docstring. Returns every signal by 'component.variable'.

    ``parameter_sets``: {component: .ssv bytes or file, or a list of them} applied after the archive's own
    (``load``'s ``extra``): the same .ssp run with other parameter values, nothing repacked.
    ``progress``: None, or a factory ``(total, label) -> context manager with update(done)`` (the study layer
    passes its progress bar); ``label`` defaults to the system's name.
    ``loop``: the stepping loop, ``"c"`` (``native``: the same calls from C), ``"python"``, or None: C when it is
    available (a C compiler; ``native.unavailable()`` says why not), else Python. Both give the same bits."""
    from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2CallbackAllocateMemoryTYPE, \
        fmi2CallbackFreeMemoryTYPE
    from fmpy import calloc, free
    if algorithm not in ALGORITHMS:
        raise SSPError(f"unknown algorithm {algorithm!r}; valid: {', '.join(ALGORITHMS)}")
    if loop is not None and loop not in LOOPS:
        raise SSPError(f"unknown stepping loop {loop!r}; valid: {', '.join(LOOPS)}")
    c_loop = None if loop == "python" else native.library()
    if loop == "c" and c_loop is None:
        raise SSPError(f"the C stepping loop is unavailable: {native.unavailable()}")
    tmp = Path(tempfile.mkdtemp(prefix="rnsfmu-ssp-"))
    slaves: list[_Slave] = []
    try:
        info = load(path, tmp, _extra_sets(parameter_sets))
        h, t_end, N = check_timing(info, step, stop)
        t0 = info.start_time
        log = _Log()
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(log)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        # fmpy's logger proxy keeps a process-wide pointer to the last logger registered: that logger (and its
        # callbacks) must outlive this run, or a later FMU message through the proxy calls freed memory
        _KEEP_ALIVE.append((log, callbacks, callbacks.logger))
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(ctypes.byref(callbacks))
        except Exception:  # noqa: BLE001 - without the proxy the messages are unformatted
            pass
        by_name = {}
        for c in info.components:
            s = _Slave(c, str(c.unzipdir), log, callbacks)
            slaves.append(s)
            by_name[c.name] = s
        parameters = _instantiate(slaves, t0, t_end)

        for s in slaves:
            s.raw_calls = s.raw()

        # signal layout: Y = every output (component order), U = every input (component order)
        y_off, off = {}, 0
        for s in slaves:
            y_off[s.name] = off
            off += s.n_out
        ny = off
        n_u = sum(s.n_in for s in slaves)
        YU = np.zeros(ny + n_u)                 # every output, then every input: one recorded row
        Y = YU[:ny]
        base = address(YU)
        u_off, off = {}, ny
        for s in slaves:
            u_off[s.name] = off
            off += s.n_in
        src = {(c.name, v.name): y_off[c.name] + i for c in slaves for i, v in enumerate(c.outputs)}
        feeds = {(b, bc): src[(a, ac)] for a, ac, b, bc in info.connections}
        for s in slaves:
            s.take = np.array([feeds[(s.name, v.name)] for v in s.inputs], dtype=np.intp)
            s.U = YU[u_off[s.name]:u_off[s.name] + s.n_in]          # a view
            s.pU, s.pY = base + 8 * u_off[s.name], base + 8 * y_off[s.name]
            # the inputs behind a LinearTransformation: (their places in U, factors, offsets)
            tr = [(i, *info.transforms[(s.name, v.name)]) for i, v in enumerate(s.inputs)
                  if (s.name, v.name) in info.transforms]
            s.lin = _linear(tr)
        order = [by_name[n] for n in info.order]
        columns = [f"{s.name}.{v.name}" for s in slaves for v in s.outputs]
        columns += [f"{s.name}.{v.name}" for s in slaves for v in s.inputs]
        rec = _Rows(len(YU))                     # grows with the run: nothing allocated up front
        gather = Y.take                          # gather(indices, None, into): into[:] = Y[indices]

        # one communication point as a list of calls (fn, instance, vrs, n, values, gather, indices, into, slave,
        # what, lin): gather (unless None) fills the inputs from the outputs, lin (unless None: places, factors,
        # offsets) transforms some of them, then fn is fmi2GetReal or fmi2SetReal
        def get(s):
            r = s.raw_calls
            return (r.get_real, r.c, address(s.vr_out), s.n_out, s.pY, None, None, None, s, "fmi2GetReal (outputs)",
                    None)

        def put(s, take=True):
            r = s.raw_calls
            return (r.set_real, r.c, address(s.vr_in), s.n_in, s.pU, gather if take else None, s.take, s.U, s,
                    "fmi2SetReal (inputs)", s.lin if take else None)

        propagate = [get(s) for s in slaves if not s.feedthrough]
        for s in order:
            propagate += ([put(s)] if s.n_in else []) + ([get(s)] if s.feedthrough else [])
        if algorithm == "gauss-seidel":
            program = propagate
        else:  # Jacobi: every output first, then every input (one gather: no output changes between the sets);
            # the feedthrough outputs re-read for the record only
            puts = [put(s, take=False) for s in slaves if s.n_in]
            if puts:
                every_input = np.concatenate([s.take for s in slaves])
                tr = [(u_off[s.name] - ny + i, *info.transforms[(s.name, v.name)]) for s in slaves
                      for i, v in enumerate(s.inputs) if (s.name, v.name) in info.transforms]
                puts[0] = puts[0][:5] + (gather, every_input, YU[ny:]) + puts[0][8:10] + (_linear(tr),)
            program = [get(s) for s in slaves] + puts + [get(s) for s in order if s.feedthrough]
        steps = [(s.raw_calls.do_step, s.raw_calls.c, s) for s in slaves]

        def fail(s, what, st, t, k):
            from types import SimpleNamespace
            data = rec.array(k)
            part = SimpleNamespace(time=t0 + h * np.arange(len(data)), columns=columns, data=data,
                                   parameters=parameters, models=models(info))
            s.fail(what, st, t, k, part)

        for fn, c, vr, n, p, take, idx, into, s, what, lin in propagate:     # initialisation: data-flow order
            if take is not None:
                _fill_inputs(take, idx, into, lin)
            st = fn(c, vr, n, p)
            if st > 1:
                fail(s, what + " after initialisation", st, t0, 0)

        every = max(1, N // 200)
        t_wall = _time.perf_counter()
        with (progress or _NoProgress)(N + 1, label or info.name) as bar:
            if c_loop is not None:
                _c_steps(c_loop, program, steps, YU, rec, t0, h, N, every, bar, fail)
            else:
                _python_steps(program, steps, YU, rec, t0, h, N, every, bar, fail)
            bar.update(N + 1)
        wall = _time.perf_counter() - t_wall
        for s in slaves:
            s.call("fmi2Terminate", s.fmu.terminate)
        return RawResult(t0 + h * np.arange(N + 1), columns, rec.array(N + 1), parameters, algorithm, wall,
                         models(info), "c" if c_loop is not None else "python")
    finally:
        for s in slaves:
            try:
                if s.instantiated:
                    s.fmu.freeInstance()
                else:
                    s.fmu.freeLibrary()
            except Exception:  # noqa: BLE001
                pass
        shutil.rmtree(tmp, ignore_errors=True)


def _python_steps(program, steps, YU, rec, t0, h, N, every, bar, fail) -> None:
    """Steps 0 .. N in Python: the program, the row, every doStep (see ``simulate``)."""
    block, j, BLOCK = None, _Rows.BLOCK, _Rows.BLOCK
    for k in range(N + 1):
        t = t0 + k * h
        for fn, c, vr, n, p, take, idx, into, s, what, lin in program:
            if take is not None:
                _fill_inputs(take, idx, into, lin)
            st = fn(c, vr, n, p)
            if st > 1:
                fail(s, what, st, t, k)
        if j == BLOCK:
            block, j = rec.new_block(), 0
        block[j] = YU
        j += 1
        if k == N:
            break
        for fn, c, s in steps:
            st = fn(c, t, h, 1)
            if st > 1:
                fail(s, f"fmi2DoStep({t:.9g}, {h:g})", st, t, k)
        if k % every == 0:
            bar.update(k + 1)


def _c_steps(lib, program, steps, YU, rec, t0, h, N, every, bar, fail) -> None:
    """Steps 0 .. N by ``native``'s loop, the same calls as ``_python_steps``: in pieces that end where a block of
    rows ends or where the Python loop updates the progress (after step k with k % every == 0, k < N)."""
    ops = (native.Op * len(program))()
    for op, (fn, c, vr, n, p, take, idx, into, _, _, lin) in zip(ops, program):
        op.fn, op.c, op.vr, op.n, op.values = _fn_address(fn), c, vr, n, p
        if take is not None:
            if idx.dtype != np.intp or not idx.flags.c_contiguous:
                raise SSPError("internal: a gather's indices must be contiguous intp")
            op.gather, op.n_gather, op.into = address(idx), len(idx), address(into)
            if lin is not None:
                op.lin_at, op.lin_factor, op.lin_offset, op.n_lin = (address(lin[0]), address(lin[1]),
                                                                     address(lin[2]), len(lin[0]))
    stp = (native.Step * len(steps))()
    for sp, (fn, c, _) in zip(stp, steps):
        sp.fn, sp.c = _fn_address(fn), c
    base, width = address(YU), YU.size
    at, where = ctypes.c_longlong(), ctypes.c_int()
    run = lib.rnsfmu_ssp_run
    block, j, BLOCK = None, _Rows.BLOCK, _Rows.BLOCK
    k = 0
    while k <= N:
        if j == BLOCK:
            block, j = rec.new_block(), 0
        m = -(-k // every) * every                  # the next progress point at or after k
        k1 = min(m + 1, k + BLOCK - j, N + 1)
        st = run(ops, len(ops), stp, len(stp), base, base, width, address(block) + 8 * width * j, k, k1, N, t0, h,
                 ctypes.byref(at), ctypes.byref(where))
        if st:
            kf, w = at.value, where.value
            t = t0 + kf * h
            if w >= 0:
                fail(program[w][8], program[w][9], st, t, kf)
            fail(steps[-1 - w][2], f"fmi2DoStep({t:.9g}, {h:g})", st, t, kf)
        j += k1 - k
        last = k1 - 1
        if last < N and last % every == 0:
            bar.update(last + 1)
        k = k1


def _fill_inputs(take, idx, into, lin) -> None:
    """A program call's gather in Python: into[:] = Y[idx], then the connections' linear transformations (``lin``:
    places, factors, offsets, or None), as native.py's loop does."""
    take(idx, None, into)
    if lin is not None:
        into[lin[0]] = lin[1] * into[lin[0]] + lin[2]


def _linear(rows):
    """(places, factors, offsets) as contiguous arrays (intp, float64, float64) of [(place, factor, offset)], or
    None for none."""
    if not rows:
        return None
    at, f, o = zip(*rows)
    return (np.ascontiguousarray(at, dtype=np.intp), np.ascontiguousarray(f, dtype=float),
            np.ascontiguousarray(o, dtype=float))


def _fn_address(fn) -> int:
    return ctypes.cast(fn, ctypes.c_void_p).value


def _extra_sets(parameter_sets) -> dict:
    """{component: [(label, bytes)]} of ``simulate``'s ``parameter_sets`` (bytes, a path, or a list of them)."""
    out = {}
    for comp, sets in (parameter_sets or {}).items():
        items = sets if isinstance(sets, (list, tuple)) else [sets]
        out[comp] = []
        for i, item in enumerate(items):
            if isinstance(item, (bytes, bytearray)):
                label, data = f"parameter set {i + 1} of {comp}", bytes(item)
            else:
                try:
                    label, data = str(item), Path(item).read_bytes()
                except OSError as exc:
                    raise SSPError(f"{item}: cannot read the parameter set of {comp}: {exc}") from None
            archive.no_doctype(data, label)
            out[comp].append((label, data))
    return out


def models(info: SystemInfo) -> dict:
    """component -> the model identifier of its FMU."""
    return {c.name: c.model_description.coSimulation.modelIdentifier for c in info.components}


def _instantiate(slaves: list[_Slave], t0: float, t_end: float) -> dict:
    """Instantiate, set the bound parameters, initialise; returns {component: {parameter: value}} as applied."""
    applied = {}
    for s in slaves:
        try:
            s.fmu.instantiate(callbacks=s.callbacks, loggingOn=True)
        except Exception:  # noqa: BLE001
            s.fail("fmi2Instantiate", 3)
        s.instantiated = True
        s.call("fmi2SetupExperiment", s.fmu.setupExperiment, None, t0, None)
        values = {v.name: _start(v) for v in s.info.model_description.modelVariables if v.causality == "parameter"}
        for b in s.info.parameters:
            v = s.info.variables[b.name]
            vr = [v.valueReference]
            try:
                if b.type == "Real":
                    s.fmu.setReal(vr, [float(b.value)])
                elif b.type == "Integer":
                    s.fmu.setInteger(vr, [int(b.value)])
                elif b.type == "Boolean":
                    s.fmu.setBoolean(vr, [bool(b.value)])
                else:
                    raise SSPError(f"{b.origin}: {b.type} parameters are not supported")
            except SSPError:
                raise
            except Exception as e:  # noqa: BLE001
                s.fail(f"setting parameter {b.name} = {b.value!r} ({b.origin})", getattr(e, "status", 3))
            values[b.name] = float(b.value)
        applied[s.name] = values
    for s in slaves:
        s.call("fmi2EnterInitializationMode", s.fmu.enterInitializationMode)
    for s in slaves:
        s.call("fmi2ExitInitializationMode", s.fmu.exitInitializationMode)
    return applied


def _start(v) -> float:
    if v.start is None:
        return float("nan")
    if v.type == "Boolean":
        return float(str(v.start).lower() in ("true", "1"))
    try:
        return float(v.start)
    except ValueError:
        return float("nan")
