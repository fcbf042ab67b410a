"""What a tool user finds in an rnsfmu FMU (issue 14 items 2 and 6).

* errors and warnings reach the logger whatever loggingOn says (FMI 2.0 sec. 2.1.5 as read in
  cosimulation.c, log_enabled); logCalls stays governed by loggingOn and the categories;
* ``documentation/index.html``: what the FMU is, every parameter / input / output with type,
  unit, start, min/max and description, the study wiring in words, the paper's citation;
* ``generationDateAndTime`` in modelDescription.xml, which changes neither the GUID nor the
  build hash (a cached build is not redone for a new date);
* an Integer option declared in ``spec.extra["enumerations"]`` is an FMI 2.0 Enumeration
  (TypeDefinitions with items, min/max kept) set with fmi2SetInteger;
* ``sources/buildDescription.xml`` valid against fmpy's fmi3BuildDescription.xsd.

Toy FMUs are built here into tmp paths; the project's planar FMUs come from the session
fixture ``fmus`` (build/fmus).
"""
from __future__ import annotations

import dataclasses
import datetime
import re
import shutil
import zipfile
from ctypes import byref
from html.parser import HTMLParser
from pathlib import Path

import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy import extract, read_model_description, simulate_fmu  # noqa: E402
from fmpy.fmi2 import FMU2Slave, fmi2CoSimulation  # noqa: E402
from fmpy.model_description import read_build_description  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from rnsfmu.fmu import build_fmu  # noqa: E402
from rnsfmu.fmu.codegen import SpecError  # noqa: E402
from test_fmu_wrapper import (_SINKS, CALLBACKS, ERROR, Built, Slave, _fmutool, feed_spec,  # noqa: E402
                              live_logger_proxy, osc_spec)

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

PAPER_TITLE = ("Task-space dynamics and motion/force control of fixed-base manipulators under reaction "
               "null-space-based redundancy resolution")
LEVELS = ("Level", [("off", 0, "no forcing"), ("low", 1, "forcing 0.1 sin(3 t)"), ("high", 2, "forcing 0.2 sin(3 t)")])


@pytest.fixture(autouse=True)
def _live_proxy():
    live_logger_proxy()


def enum_spec():
    """The toy oscillator of test_fmu_wrapper with its Integer 'n' declared as an Enumeration."""
    spec = osc_spec()
    spec.model_identifier = "doc_osc"
    spec.extra = {"enumerations": {"n": LEVELS}}
    return spec


@pytest.fixture(scope="module")
def toys(tmp_path_factory):
    out = tmp_path_factory.mktemp("doc_fmus")
    res = {}
    for key, make in (("enum", enum_spec), ("feed", feed_spec)):
        spec = make()
        fmu = build_fmu(spec, out)
        res[key] = Built(spec, fmu, Path(extract(str(fmu), str(out / f"{key}_unzipped"))))
    return res


def messages(s: Slave) -> list[tuple[int, str, str]]:
    return list(s.messages)


# ------------------------------------------------------- errors always reported

def test_errors_are_logged_with_logging_off(toys):
    s = Slave(toys["feed"], "quiet", logging=False)
    # out of order: doStep in state instantiated
    s.expect_error(s.fmu.doStep, 0.0, 0.01, reason="fmi2DoStep: not allowed in state instantiated")
    assert all(cat == "logStatusError" for _, cat, _ in s.messages)
    s.expect_error(s.fmu.setReal, [999], [1.0], reason="unknown value reference 999")
    # the rest stays governed by loggingOn: no call trace, even when logCalls is named while off
    s.messages.clear()
    s.fmu.setDebugLogging(False, ["logCalls"])
    s.start()
    s.fmu.doStep(0.0, 0.01)
    assert s.messages == []
    s.fmu.setDebugLogging(True, ["logCalls"])
    s.fmu.doStep(0.01, 0.01)
    assert any(m == "fmi2DoStep" and cat == "logCalls" for _, cat, m in s.messages)
    s.close()


def test_instantiate_refusal_is_logged_with_logging_off(toys):
    b = toys["feed"]
    f = FMU2Slave(guid=b.md.guid, unzipDirectory=str(b.unzip), modelIdentifier="toy_feed", instanceName="x")
    msgs = _SINKS.setdefault("refused-quiet", [])
    loc = b.unzip.as_uri().encode()
    assert not f.fmi2Instantiate(b"refused-quiet", fmi2CoSimulation, b"{wrong}", loc, byref(CALLBACKS), 0, 0)
    assert msgs and msgs[-1][0] == ERROR and "GUID" in msgs[-1][2]


# ------------------------------------------------------------ documentation

class _Page(HTMLParser):
    """Text of the page and its tables as lists of rows of cell texts."""

    def __init__(self, text: str):
        super().__init__()
        self.tables, self.text, self._cell = [], [], None
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th"):
            self.tables[-1][-1].append("".join(self._cell).strip())
            self._cell = None

    def handle_data(self, data):
        self.text.append(data)
        if self._cell is not None:
            self._cell.append(data)


def page_of(fmu: Path) -> tuple[str, _Page]:
    with zipfile.ZipFile(fmu) as z:
        text = z.read("documentation/index.html").decode("utf-8")
    return text, _Page(text)


def _fmt(x, typ):
    if x is None:
        return ""
    if typ == "Boolean":
        return "true" if x else "false"
    return str(int(x)) if typ == "Integer" else repr(float(x))


def check_tables(page: _Page, spec):
    """One table per kind, one row per variable in value-reference order, with what the spec says."""
    kinds = [("parameter", spec.parameters), ("input", spec.inputs), ("output", spec.outputs)]
    tables = iter(page.tables)
    for kind, vs in kinds:
        if not vs:
            continue
        rows = next(tables)
        head, body = rows[0], rows[1:]
        assert [r[0] for r in body] == [v.name for v in vs], kind
        col = {h: i for i, h in enumerate(head)}
        for v, r in zip(vs, body):
            assert r[col["description"]].startswith(v.description)
            if v.type == "Real":
                assert r[col["unit"]] == (v.unit or "1")
            if "start" in col:
                assert r[col["start"]] == _fmt(v.start, v.type)
            if v.type == "Real":
                assert r[col["min"]] == _fmt(v.min, v.type) and r[col["max"]] == _fmt(v.max, v.type)


def test_planar_fmus_have_documentation(fmus):
    from rnsfmu.fmu.models import all_specs
    specs = {s.model_identifier: s for s in all_specs()}
    for mid, fmu in fmus.items():
        text, page = page_of(fmu)
        words = " ".join("".join(page.text).split())
        md = read_model_description(str(fmu))
        assert mid in words and md.description in words
        assert PAPER_TITLE in words and "Robotica" in words and "10.1017/S0263574715000466" in words
        assert "Nenchev" in words and "Okawa" in words and "Sone" in words
        check_tables(page, specs[mid])
        assert "planar study" in words, mid
    _, plant = page_of(fmus["rnsfmu_plant"])
    words = " ".join("".join(plant.text).split())
    assert "this FMU is the plant" in words
    assert "sends to the controller: theta[1]" in words and "f_normal (as f_meas)" in words
    assert "receives from the controller: tau[1], tau[2], tau[3]." in words
    _, ctrl = page_of(fmus["rnsfmu_rns_controller"])
    words = " ".join("".join(ctrl.text).split())
    assert "receives from the trajectory: x_des, v_des, a_des, f_des." in words
    # the fb_mode option of RNS-C: its range shown (Integer 0..2) and its meaning in the description (an Integer,
    # not an Enumeration: libcosim would not apply an SSP value to an Enumeration, tests/test_ssp.py)
    row = next(r for r in ctrl.tables[0] if r[0] == "fb_mode")
    assert row[1] == "Integer" and row[5:7] == ["0", "2"] and "1 delayed" in row[7]


def test_toy_documentation(toys):
    b = toys["enum"]
    text, page = page_of(b.fmu)
    check_tables(page, b.spec)
    words = " ".join("".join(page.text).split())
    assert "not a component of one of the project's studies" in words
    assert "-DFMI2_FUNCTION_PREFIX=doc_osc_" in words
    row = next(r for r in page.tables[0] if r[0] == "n")
    assert row[1] == "Enumeration (Level)" and row[5:7] == ["0", "2"]
    assert "0 = off: no forcing; 1 = low" in row[7]
    assert (b.unzip / "documentation" / "index.html").is_file()  # extracted like any other member


def test_spatial_wiring_is_found():
    from rnsfmu.fmu import docs
    from rnsfmu.fmu.spatial_models import arm_specs
    from rnsfmu.plant.arms import arm_description
    specs = {s.model_identifier: s for s in arm_specs(arm_description("panda"))}
    found = {mid: docs.study_wiring(s) for mid, s in specs.items()}
    assert all(w is not None and "spatial study" in w[0] for w in found.values()), found
    plant = next(w for mid, w in found.items() if mid.endswith("_plant"))
    assert ("plant", "f_normal", "controller", "f_meas") in plant[3]


# ------------------------------------------------------- generationDateAndTime

def test_generation_date_changes_neither_guid_nor_build(tmp_path, monkeypatch):
    spec = feed_spec()
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "0")
    a = build_fmu(spec, tmp_path / "a")
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "86400")
    b = build_fmu(spec, tmp_path / "b")
    ma, mb = read_model_description(str(a)), read_model_description(str(b))
    assert ma.generationDateAndTime == "1970-01-01T00:00:00Z"
    assert mb.generationDateAndTime == "1970-01-02T00:00:00Z"
    assert ma.guid == mb.guid
    stamp = lambda f: (f.parent / f.stem / "build.sha256").read_text()  # noqa: E731
    assert stamp(a) == stamp(b)
    before = a.stat().st_mtime_ns
    assert build_fmu(spec, tmp_path / "a") == a and a.stat().st_mtime_ns == before  # cached: not redone
    assert read_model_description(str(a)).generationDateAndTime == "1970-01-01T00:00:00Z"
    monkeypatch.delenv("SOURCE_DATE_EPOCH")
    from rnsfmu.fmu import mdesc
    now = datetime.datetime.now(datetime.timezone.utc)
    got = datetime.datetime.strptime(mdesc.generation_date(), "%Y-%m-%dT%H:%M:%SZ").replace(
        tzinfo=datetime.timezone.utc)
    assert abs((got - now).total_seconds()) < 60
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "yesterday")
    with pytest.raises(ValueError, match="SOURCE_DATE_EPOCH"):
        mdesc.generation_date()


# ------------------------------------------------------------- Enumeration

def test_enumeration_option(toys, tmp_path):
    b = toys["enum"]
    assert validate_fmu(str(b.fmu)) == []
    r = _fmutool(b.fmu)
    assert r.returncode == 0 and "No semantic error" in r.stdout + r.stderr, r.stdout + r.stderr
    md = b.md
    n = next(v for v in md.modelVariables if v.name == "n")
    assert n.type == "Enumeration" and n.declaredType.name == "Level"
    assert (n.start, n.min, n.max) == ("2", "0", "2")
    assert [(i.name, i.value) for i in n.declaredType.items] == [("off", "0"), ("low", "1"), ("high", "2")]
    # set with fmi2SetInteger like an Integer; outside the items: refused with the reason
    s = Slave(b, "enum")
    s.fmu.setInteger([b.vr["n"]], [0])
    s.start()
    assert s.fmu.getInteger([b.vr["n"]]) == [0]
    s.expect_error(s.fmu.setInteger, [b.vr["n"]], [3], reason="outside its range")
    s.fmu.setInteger([b.vr["n"]], [1])
    s.close()
    # the same numbers as the Integer toy (only the modelDescription differs)
    res = simulate_fmu(str(b.fmu), stop_time=0.05, output_interval=0.01, start_values={"n": 1}, output=["q"])
    plain = build_fmu(dataclasses.replace(osc_spec(), model_identifier="doc_osc_int"), tmp_path)
    ref = simulate_fmu(str(plain), stop_time=0.05, output_interval=0.01, start_values={"n": 1}, output=["q"])
    assert list(res["q"]) == list(ref["q"])


@pytest.mark.parametrize("decl, match", [
    (("Level", [("off", 0), ("high", 2)]), "consecutive"),
    (("Level", [("off", 0), ("off", 1), ("high", 2)]), "duplicate item"),
    (("Level", [("off", 0), ("on", 1)]), "start 2 is not an item"),
    (("9bad", [("off", 0)]), "identifier"),
])
def test_enumeration_refused(decl, match):
    spec = enum_spec()
    spec.extra = {"enumerations": {"n": decl}}
    from rnsfmu.fmu.codegen import validate
    with pytest.raises(SpecError, match=match):
        validate(spec)


def test_enumeration_needs_an_integer():
    from rnsfmu.fmu.codegen import validate
    spec = enum_spec()
    spec.extra = {"enumerations": {"k": LEVELS}}
    with pytest.raises(SpecError, match="needs an Integer"):
        validate(spec)
    spec.extra = {"enumerations": {"nope": LEVELS}}
    with pytest.raises(SpecError, match="no such variable"):
        validate(spec)


# ------------------------------------------------------- buildDescription.xml

def test_build_description(toys, fmus):
    for fmu in [toys["enum"].fmu, *fmus.values()]:
        md = read_model_description(str(fmu))
        mid = md.coSimulation.modelIdentifier
        (bc,) = read_build_description(str(fmu), validate=True)  # fmpy's fmi3BuildDescription.xsd
        assert bc.modelIdentifier == mid
        (fs,) = bc.sourceFileSets
        assert fs.language == "C99"
        assert fs.sourceFiles == md.buildConfigurations[0].sourceFileSets[0].sourceFiles
        with zipfile.ZipFile(fmu) as z:
            names = set(z.namelist())
        assert all(f"sources/{f}" in names for f in fs.sourceFiles)
        (pd,) = fs.preprocessorDefinitions
        assert (pd.name, pd.value, pd.optional) == ("FMI2_FUNCTION_PREFIX", f"{mid}_", True)
        assert re.search(r"static", pd.description)


# ------------------------------------------------------------------ model.png (issue 14 item 6)
def test_every_study_fmu_has_its_icon(fmus):
    """model.png at the archive's root: a 128 x 128 PNG, one per kind of FMU (the plant's arm, the laws' labels)."""
    import struct
    icons = {}
    for mid, path in fmus.items():
        with zipfile.ZipFile(path) as z:
            assert "model.png" in z.namelist(), mid
            data = z.read("model.png")
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        width, height = struct.unpack(">II", data[16:24])
        assert (width, height) == (128, 128)
        icons[mid] = data
    assert len(set(icons.values())) == len(icons)        # plant, RNS-C, OS-C, reference: four different pictures


def test_icon_is_drawn_from_the_arm():
    """The icon's points are the arm's joint origins and EE at its start pose, from the plant model."""
    import numpy as np
    from rnsfmu.fmu.docs import icon_data, icon_png
    from rnsfmu.plant import PlantSystem, paper_arm
    plant = PlantSystem(paper_arm())
    data = icon_data("plant", plant.desc)
    x, z = data["points"]
    ee = np.array(plant.arm.functions()["ee"](plant.desc.q0, plant.arm.layout.values)[0]).ravel()
    assert (x[0], z[0]) == (0.0, 0.0)
    assert x[-1] == pytest.approx(ee[0], abs=1e-6) and z[-1] == pytest.approx(ee[2], abs=1e-6)
    assert icon_png(data) == icon_png(data)           # deterministic (the build hash relies on it)
    with pytest.raises(ValueError, match="unknown icon kind"):
        icon_data("robot")
