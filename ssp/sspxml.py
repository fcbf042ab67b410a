"""Generic SSP 1.0 writing and checking: system descriptions (.ssd), parameter sets (.ssv), .ssp archives.

Nothing here knows the study; ``rnsfmu.families.planar.system`` describes the system as the data of
this module (:class:`System`, :class:`Component`, :class:`Connector`, :class:`ParameterSet`).

Choices (SSP 1.0, checked against the normative XSDs that fmpy ships in ``fmpy/ssp/schema``):

* every connector carries its type (``ssc:Real unit=...``, ``ssc:Integer``, ``ssc:Boolean``) and
  every unit used is defined once in ``ssd:Units`` (``ssc:Unit`` / ``ssc:BaseUnit`` exponents,
  from :func:`rnsfmu.fmu.units.base_unit_attributes`, the same as the FMUs' ``UnitDefinitions``);
* a component's parameters come from ``ssd:ParameterBinding source="resources/<name>.ssv"``
  (names in the set are the FMU's variable names; no prefix);
* SSP 1.0 has no element for a fixed communication step. The step goes where libcosim reads it:
  ``ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation type="com.opensimulationplatform"``
  holding ``osp:Algorithm/osp:FixedStepAlgorithm baseStepSize``; ``DefaultExperiment`` carries
  ``startTime`` / ``stopTime``. The fmpy runner reads the same annotation;
* libcosim parses with boost property_tree and matches *literal* prefixes, so the documents are
  written with exactly the prefixes ``ssd``, ``ssc``, ``ssv`` and ``osp``.
"""
from __future__ import annotations

import io
import math
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from lxml import etree

from ..fmu.units import base_unit_attributes

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
OSP_ANNOTATION = "com.opensimulationplatform"
SSD_NAME = "SystemStructure.ssd"
TYPES = ("Real", "Integer", "Boolean")
SCHEMAS = {"ssd": "SystemStructureDescription.xsd", "ssv": "SystemStructureParameterValues.xsd"}


class SSPError(ValueError):
    """A system description, parameter set or archive that cannot be used; names the file and the element."""


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def where(filename: str, el=None) -> str:
    """'file: <Tag name="..."> (line N)' for messages."""
    if el is None:
        return filename
    tag = etree.QName(el).localname if isinstance(el.tag, str) else str(el.tag)
    name = el.get("name")
    what = f"<{tag}{f' name={name!r}' if name is not None else ''}>"
    return f"{filename}: {what} (line {el.sourceline})"


# --------------------------------------------------------------------------- data

@dataclass(frozen=True)
class Connector:
    name: str
    kind: str                      # input | output
    type: str = "Real"             # Real | Integer | Boolean
    unit: str | None = None        # Real only; "" or None: no unit attribute


@dataclass(frozen=True)
class Parameter:
    name: str
    type: str                      # Real | Integer | Boolean
    value: float | int | bool
    unit: str | None = None


@dataclass
class ParameterSet:
    name: str
    parameters: list[Parameter]
    description: str = ""


@dataclass
class Component:
    name: str
    source: str                    # path inside the archive, e.g. resources/plant.fmu
    connectors: list[Connector]
    parameter_sources: list[str] = field(default_factory=list)   # resources/<x>.ssv


@dataclass
class System:
    name: str
    components: list[Component]
    connections: list[tuple[str, str, str, str]]   # (start element, start connector, end element, end connector)
    description: str = ""
    start_time: float = 0.0
    stop_time: float | None = None
    step_size: float | None = None


# --------------------------------------------------------------------------- writing

def _num(value, typ: str) -> str:
    if typ == "Boolean":
        return "true" if bool(value) else "false"
    if typ == "Integer":
        if float(value) != int(value):
            raise SSPError(f"Integer value {value!r} is not an integer")
        return str(int(value))
    v = float(value)
    if not math.isfinite(v):
        raise SSPError(f"Real value {value!r} is not finite")
    return repr(v)


def _units_element(parent, prefix: str, units) -> None:
    units = sorted({u for u in units if u})
    if not units:
        return
    el = etree.SubElement(parent, _q(prefix, "Units"))
    for u in units:
        unit = etree.SubElement(el, _q("ssc", "Unit"), name=u)
        etree.SubElement(unit, _q("ssc", "BaseUnit"), base_unit_attributes(u))


def _tostring(root) -> bytes:
    etree.indent(root, space="  ")
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def ssd_bytes(system: System, generation_tool: str = "rnsfmu") -> bytes:
    """The ``SystemStructure.ssd`` of ``system``."""
    root = etree.Element(_q("ssd", "SystemStructureDescription"), nsmap=dict(NS),
                         version="1.0", name=system.name, generationTool=generation_tool)
    sysel = etree.SubElement(root, _q("ssd", "System"), name=system.name)
    if system.description:
        sysel.set("description", system.description)
    elements = etree.SubElement(sysel, _q("ssd", "Elements"))
    units = set()
    for comp in system.components:
        c = etree.SubElement(elements, _q("ssd", "Component"), name=comp.name, source=comp.source,
                             type="application/x-fmu-sharedlibrary", implementation="CoSimulation")
        if comp.connectors:
            cs = etree.SubElement(c, _q("ssd", "Connectors"))
            for con in comp.connectors:
                if con.type not in TYPES:
                    raise SSPError(f"connector {comp.name}.{con.name}: type {con.type!r} is not one of {TYPES}")
                ce = etree.SubElement(cs, _q("ssd", "Connector"), name=con.name, kind=con.kind)
                te = etree.SubElement(ce, _q("ssc", con.type))
                if con.type == "Real" and con.unit:
                    te.set("unit", con.unit)
                    units.add(con.unit)
        if comp.parameter_sources:
            pbs = etree.SubElement(c, _q("ssd", "ParameterBindings"))
            for src in comp.parameter_sources:
                etree.SubElement(pbs, _q("ssd", "ParameterBinding"), type="application/x-ssp-parameter-set",
                                 source=src)
    if system.connections:
        conns = etree.SubElement(sysel, _q("ssd", "Connections"))
        for a, ac, b, bc in system.connections:
            etree.SubElement(conns, _q("ssd", "Connection"), startElement=a, startConnector=ac,
                             endElement=b, endConnector=bc)
    _units_element(root, "ssd", units)
    de = etree.SubElement(root, _q("ssd", "DefaultExperiment"), startTime=repr(float(system.start_time)))
    if system.stop_time is not None:
        de.set("stopTime", repr(float(system.stop_time)))
    if system.step_size is not None:
        anns = etree.SubElement(de, _q("ssd", "Annotations"))
        ann = etree.SubElement(anns, _q("ssc", "Annotation"), type=OSP_ANNOTATION)
        alg = etree.SubElement(ann, _q("osp", "Algorithm"))
        etree.SubElement(alg, _q("osp", "FixedStepAlgorithm"), baseStepSize=repr(float(system.step_size)))
    return _tostring(root)


def ssv_bytes(pset: ParameterSet, generation_tool: str = "rnsfmu") -> bytes:
    """The ``.ssv`` document of one parameter set."""
    nsmap = {k: NS[k] for k in ("ssv", "ssc")}
    root = etree.Element(_q("ssv", "ParameterSet"), nsmap=nsmap, version="1.0", name=pset.name,
                         generationTool=generation_tool)
    if pset.description:
        root.set("description", pset.description)
    ps = etree.SubElement(root, _q("ssv", "Parameters"))
    units = set()
    for p in pset.parameters:
        if p.type not in TYPES:
            raise SSPError(f"parameter {p.name}: type {p.type!r} is not one of {TYPES}")
        pe = etree.SubElement(ps, _q("ssv", "Parameter"), name=p.name)
        te = etree.SubElement(pe, _q("ssv", p.type), value=_num(p.value, p.type))
        if p.type == "Real" and p.unit:
            te.set("unit", p.unit)
            units.add(p.unit)
    _units_element(root, "ssv", units)
    return _tostring(root)


def write_ssp(path, ssd: bytes, resources: dict[str, bytes | Path]) -> Path:
    """Zip ``SystemStructure.ssd`` at the root and ``resources`` (archive name -> bytes or file); atomic: written to
    a temporary file of a unique name in the same folder, then renamed over ``path`` (so two processes packing the
    same archive at once each leave a complete one, and a reader never sees half an archive)."""
    path = Path(path)

    def fill(f):
        with zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr(SSD_NAME, ssd)
            for name, data in resources.items():
                if isinstance(data, (bytes, bytearray)):
                    z.writestr(name, bytes(data))
                else:
                    z.write(data, name)
    return atomic_write(path, fill)


def atomic_write(path, fill, mode: str = "wb") -> Path:
    """Write ``path`` through ``fill(file)`` into a fresh temporary file beside it (``tempfile.mkstemp``: a unique
    name, created new), then ``os.replace`` it onto ``path``; on any error the temporary file is removed and
    ``path`` is as it was. The folder is created if needed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8", "newline": ""})) as f:
            fill(f)
        os.chmod(tmp, 0o644 & ~UMASK)   # as open() would have made it (mkstemp: 0600)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


UMASK = _umask()                   # read once, at import (os.umask sets it process-wide)


# --------------------------------------------------------------------------- reading and checking

_schemas: dict[str, etree.XMLSchema] = {}


def schema(kind: str) -> etree.XMLSchema:
    """The SSP 1.0 XSD of ``kind`` ('ssd' or 'ssv'), as shipped with fmpy."""
    if kind not in _schemas:
        import fmpy.ssp
        d = Path(fmpy.ssp.__file__).resolve().parent / "schema"
        _schemas[kind] = etree.XMLSchema(etree.parse(str(d / SCHEMAS[kind])))
    return _schemas[kind]


def parse(data: bytes, filename: str, kind: str) -> etree._ElementTree:
    """Parse and validate one document; SSPError names the file, line and element on failure."""
    try:
        tree = etree.parse(io.BytesIO(data), etree.XMLParser(remove_blank_text=False, resolve_entities=False))
    except etree.XMLSyntaxError as e:
        raise SSPError(f"{filename}: not well-formed XML: {e}") from None
    sch = schema(kind)
    if not sch.validate(tree):
        msgs = [f"line {e.line}: {e.message}" for e in sch.error_log]
        raise SSPError(f"{filename}: not a valid SSP 1.0 {kind.upper()} document "
                       f"({SCHEMAS[kind]}):\n  " + "\n  ".join(msgs[:10]))
    return tree


def default_experiment(tree: etree._ElementTree, filename: str = SSD_NAME) -> tuple[float, float | None, float | None]:
    """(startTime, stopTime, OSP baseStepSize) of an SSD tree (None where absent)."""
    de = tree.getroot().find("ssd:DefaultExperiment", NS)
    if de is None:
        return 0.0, None, None
    try:
        start = float(de.get("startTime", 0.0))
        stop = float(de.get("stopTime")) if de.get("stopTime") is not None else None
    except ValueError:
        raise SSPError(f"{where(filename, de)}: startTime/stopTime are not numbers") from None
    step = None
    for ann in de.findall("ssd:Annotations/ssc:Annotation", NS):
        if ann.get("type") != OSP_ANNOTATION:
            continue
        for alg in ann.findall("osp:Algorithm/*", NS):
            if not isinstance(alg.tag, str):        # a comment or processing instruction
                continue
            if alg.tag != _q("osp", "FixedStepAlgorithm"):
                raise SSPError(f"{where(filename, alg)}: unknown OSP algorithm (only osp:FixedStepAlgorithm)")
            try:
                step = float(alg.get("baseStepSize"))
            except (TypeError, ValueError):
                raise SSPError(f"{where(filename, alg)}: baseStepSize {alg.get('baseStepSize')!r} "
                               f"is not a number") from None
    return start, stop, step


def connector_types(tree: etree._ElementTree) -> dict[tuple[str, str], tuple[str, str | None, int]]:
    """(component, connector) -> (type, unit, line) as written in the SSD (fmpy's read_ssd drops them)."""
    out = {}
    for comp in tree.getroot().iterfind(".//ssd:Component", NS):
        for con in comp.iterfind("ssd:Connectors/ssd:Connector", NS):
            typ, unit = None, None
            for t in ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary"):
                te = con.find(f"ssc:{t}", NS)
                if te is not None:
                    typ, unit = t, te.get("unit")
                    break
            out[(comp.get("name"), con.get("name"))] = (typ, unit, con.sourceline)
    return out


def unit_definitions(tree: etree._ElementTree) -> dict[str, tuple]:
    """unit name -> (kg, m, s, A, K, mol, cd, rad, factor, offset) from ssd:Units / ssv:Units."""
    out = {}
    for u in tree.getroot().iterfind("*/ssc:Unit", NS):
        bu = u.find("ssc:BaseUnit", NS)
        a = dict(bu.attrib) if bu is not None else {}
        out[u.get("name")] = tuple(int(a.get(k, 0)) for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad")) + (
            float(a.get("factor", 1.0)), float(a.get("offset", 0.0)))
    return out


def unit_signature(unit: str) -> tuple:
    """The signature of a unit string in the form of :func:`unit_definitions` (FMU units)."""
    a = base_unit_attributes(unit)
    return tuple(int(a.get(k, 0)) for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad")) + (
        float(a.get("factor", 1.0)), float(a.get("offset", 0.0)))


# --------------------------------------------------------------------------- a system of FMU files

def _interface(fmu: Path):
    from fmpy import read_model_description
    try:
        return read_model_description(str(fmu), validate=False)
    except Exception as e:  # noqa: BLE001 - fmpy raises plain Exceptions
        raise SSPError(f"{fmu}: cannot read modelDescription.xml: {e}") from None


def value_type(var) -> str:
    """The SSP type of an FMU variable's values: an FMI 2.0 Enumeration is set and got as the Integer it is
    (fmi2SetInteger), so it is bound with ssv:Integer and connected as ssc:Integer (what libcosim reads)."""
    return "Integer" if var.type == "Enumeration" else var.type


def _binding(var, value, where: str) -> Parameter:
    if var.causality != "parameter":
        raise SSPError(f"{where}: {var.name!r} is a {var.causality}, not a parameter")
    if var.type == "Boolean":
        return Parameter(var.name, "Boolean", bool(value))
    if value_type(var) == "Integer":
        return Parameter(var.name, "Integer", int(round(value)))
    return Parameter(var.name, "Real", float(value), var.unit or None)


def pack_fmus(path, name: str, fmus: dict, values: dict, connections, description: str = "",
              start_time: float = 0.0, stop_time: float | None = None, step_size: float | None = None) -> Path:
    """Write the archive ``path`` of the system ``name``: one component per entry of ``fmus`` (component ->
    .fmu file, in data-flow order), typed connectors from each FMU's modelDescription, one parameter set
    ``resources/<component>.ssv`` of ``values[component]`` ({parameter name: value}), the ``connections``.
    Every document is checked against the SSP 1.0 XSDs before the archive is written."""
    comps, ssvs = [], {}
    for comp, fmu in fmus.items():
        fmu = Path(fmu)
        md = _interface(fmu)
        by_name = {v.name: v for v in md.modelVariables}
        connectors = [Connector(v.name, v.causality, value_type(v), (v.unit or None) if v.type == "Real" else None)
                      for v in md.modelVariables if v.causality in ("input", "output")]
        params = []
        for pname, value in values.get(comp, {}).items():
            if pname not in by_name:
                raise SSPError(f"{fmu}: system {name!r} sets {comp} parameter {pname!r}, which the FMU does not have")
            params.append(_binding(by_name[pname], value, str(fmu)))
        ssv = f"resources/{comp}.ssv"
        ssvs[ssv] = ssv_bytes(ParameterSet(name, params, f"{comp} parameters of {name}"))
        comps.append(Component(comp, f"resources/{fmu.name}", connectors, [ssv]))
    system = System(name, comps, list(connections), description or name, start_time, stop_time, step_size)
    ssd = ssd_bytes(system)
    parse(ssd, SSD_NAME, "ssd")                       # never write an invalid document
    for ssv, data in ssvs.items():
        parse(data, ssv, "ssv")
    resources = dict(ssvs)
    resources.update({c.source: Path(fmus[c.name]) for c in system.components})
    return write_ssp(path, ssd, resources)
