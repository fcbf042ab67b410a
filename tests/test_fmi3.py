"""The FMI 3.0 FMUs (``rnsfmu build --fmi 3``: builder.build_fmu(..., fmi_version=3), fmi3Functions.c over the core
cosimulation.c, mdesc.model_description(..., fmi_version=3)).

* the four planar FMUs as FMI 3.0 are valid for fmpy's FMI 3 schema and checks, with 1-D arrays for the
  joint vectors, ``time`` as the independent variable and only fmi3* exports (the check can fail: the
  same binary fails the FMI 2.0 check);
* study1-rns run through the FMI 3.0 FMUs (fmpy's FMU3Slave in a Gauss-Seidel master loop like
  ssp/runner.py) equals the FMI 2.0 FMUs' run through the project's runner to 1e-12, every signal;
* fmi3GetDirectionalDerivative and fmi3GetAdjointDerivative (CasADi forward and reverse mode) of the RNS
  controller equal central finite differences and each other's transpose; in initialization mode through
  x0 = init(p) (the plant's d theta / d theta0 is the identity);
* refused calls (order, types, nValues, ranges, non-finite values, token, event mode) return fmi3Error with
  a logged reason and leave the instance usable; FMU state get/set and serialize/deserialize round trips;
* the cross-compiled binaries (x86_64-windows, x86_64-darwin, aarch64-darwin) of the trajectory FMU.
"""
from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
FMU3_DIR = ROOT / "build" / "fmus3"
IDS = ("rnsfmu_plant", "rnsfmu_rns_controller", "rnsfmu_os_controller", "rnsfmu_trajectory")


@pytest.fixture(scope="session")
def fmus3() -> dict:
    from rnsfmu.fmu.models import build_all
    return build_all(FMU3_DIR, fmi_version=3)


class Log:
    """fmi3LogMessageCallback collecting (status, category, message)."""

    def __init__(self):
        self.messages = []

    def __call__(self, env, status, category, message):
        self.messages.append((status, category.decode(), message.decode()))

    def text(self) -> str:
        return "\n".join(m for _, _, m in self.messages)


class Comp:
    """One FMI 3.0 FMU under fmpy's FMU3Slave, with its variables' elements under their FMI 2.0 names."""

    def __init__(self, path, name, tmp, log=None, loggingOn=False, **inst):
        import fmpy
        from fmpy.fmi3 import FMU3Slave
        self.md = fmpy.read_model_description(str(path), validate=True)
        unzip = Path(tmp) / name
        with zipfile.ZipFile(path) as z:
            z.extractall(unzip)
        self.log = log or Log()
        self.fmu = FMU3Slave(guid=self.md.guid, unzipDirectory=str(unzip),
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.fmu.instantiate(loggingOn=loggingOn, logMessage=self.log, **inst)

    def elements(self, v) -> list[str]:
        if not v.dimensions:
            return [v.name]
        return [f"{v.name}[{k}]" for k in range(1, int(v.dimensions[0].start) + 1)]

    def of(self, causality):
        return [v for v in self.md.modelVariables if v.causality == causality]

    def set_parameters(self, values: dict):
        """FMI 2.0 scalar names -> values, set per FMI 3.0 variable (arrays: the start values elsewhere)."""
        for v in self.of("parameter"):
            names = self.elements(v)
            if not any(n in values for n in names):
                continue
            start = str(v.start).split()
            vals = [values.get(n, float(s) if v.type == "Float64" else s) for n, s in zip(names, start)]
            if v.type == "Float64":
                self.fmu.setFloat64([v.valueReference], [float(x) for x in vals])
            elif v.type == "Int32":
                self.fmu.setInt32([v.valueReference], [int(float(x)) for x in vals])
            elif v.type == "Enumeration":
                self.fmu.setInt64([v.valueReference], [int(float(x)) for x in vals])
            else:
                self.fmu.setBoolean([v.valueReference], [str(x) in ("1", "1.0", "true") for x in vals])

    def free(self):
        try:
            self.fmu.freeInstance()
        except Exception:  # noqa: BLE001
            pass


def _study(name="study1-rns"):
    from rnsfmu.families.planar.system import COMPONENTS, connections, fmu_identifiers, parameter_values
    from rnsfmu.scenarios import load_scenario
    s = load_scenario(name)
    return s, COMPONENTS, fmu_identifiers(s.controller), connections(len(s.theta0)), parameter_values(s)


def run_fmi3(fmus3, tmp, name="study1-rns"):
    """The study through the FMI 3.0 FMUs: Gauss-Seidel as ssp/runner.py (trajectory -> controller -> plant)."""
    s, comps, ids, conns, values = _study(name)
    h, N = s.sampling_period, int(round(s.stop_time / s.sampling_period))
    C = {c: Comp(fmus3[ids[c]], c, tmp) for c in comps}
    try:
        for c in comps:
            C[c].set_parameters(values[c])
            C[c].fmu.enterInitializationMode(startTime=0.0)
            C[c].fmu.exitInitializationMode()
        outs = {c: C[c].of("output") for c in comps}
        ins = {c: C[c].of("input") for c in comps}
        out_names = {c: [n for v in outs[c] for n in C[c].elements(v)] for c in comps}
        in_names = {c: [n for v in ins[c] for n in C[c].elements(v)] for c in comps}
        src = {(b, bc): (a, ac) for a, ac, b, bc in conns}
        Y = {}

        def get(c):
            vals = C[c].fmu.getFloat64([v.valueReference for v in outs[c]], len(out_names[c]))
            Y.update({(c, n): x for n, x in zip(out_names[c], vals)})

        def put(c):
            vals = [Y[src[(c, n)]] for n in in_names[c]]
            C[c].fmu.setFloat64([v.valueReference for v in ins[c]], vals)
            Y.update({(c, n): x for n, x in zip(in_names[c], vals)})

        columns = [(c, n) for c in comps for n in out_names[c] + in_names[c]]
        rows = []
        for k in range(N + 1):
            t = k * h
            get("plant")
            get("trajectory")
            put("controller")
            get("controller")
            put("plant")
            rows.append([Y[col] for col in columns])
            if k == N:
                break
            for c in comps:
                C[c].fmu.doStep(t, h)
        return {f"{c}.{n}": np.array(col) for (c, n), col in zip(columns, np.array(rows).T)}
    finally:
        for c in C.values():
            c.free()


# ---------------------------------------------------------------------------------------------- the archive

@pytest.mark.slow
def test_schema_and_checks(fmus3):
    """fmpy's FMI 3 schema and its validate_fmu checks pass; arrays, time and the CoSimulation flags."""
    import fmpy
    from fmpy.validation import validate_fmu
    for mid in IDS:
        assert validate_fmu(str(fmus3[mid])) == [], mid
        md = fmpy.read_model_description(str(fmus3[mid]), validate=True)
        assert md.fmiVersion == "3.0" and md.coSimulation.modelIdentifier == mid
        t = md.modelVariables[0]
        assert (t.name, t.valueReference, t.causality) == ("time", 0, "independent")
        with zipfile.ZipFile(fmus3[mid]) as z:
            names = set(z.namelist())
            cs = ET.fromstring(z.read("modelDescription.xml")).find("CoSimulation")
        # (fmpy 0.3.32 reads FMI 2.0's providesDirectionalDerivative also in FMI 3.0: the XML itself)
        assert cs.get("providesDirectionalDerivatives") == cs.get("providesAdjointDerivatives") == "true"
        assert cs.get("hasEventMode") == "false" and cs.get("canGetAndSetFMUState") == "true"
        assert f"binaries/x86_64-linux/{mid}.so" in names
        assert {"sources/fmi3Functions.h", "sources/buildDescription.xml", "documentation/index.html"} <= names
        f2 = ROOT / "build" / "fmus" / f"{mid}.fmu"
        if f2.is_file():
            with zipfile.ZipFile(f2) as z2, zipfile.ZipFile(fmus3[mid]) as z3:
                if "model.png" in z2.namelist():    # the icon, where FMI 3.0 keeps it
                    assert z3.read("terminalsAndIcons/icon.png") == z2.read("model.png")
    md = fmpy.read_model_description(str(fmus3["rnsfmu_plant"]))
    v = {x.name: x for x in md.modelVariables}
    for name, causality in (("theta", "output"), ("theta_dot", "output"), ("tau", "input"),
                            ("theta0", "parameter")):
        assert v[name].causality == causality and [d.start for d in v[name].dimensions] == [3], name
    assert "theta[1]" not in v and v["ee_x"].dimensions == []
    # the same scalar parameters and start values as the FMI 2.0 FMU
    md2 = fmpy.read_model_description(str(ROOT / "build" / "fmus" / "rnsfmu_plant.fmu")) \
        if (ROOT / "build" / "fmus" / "rnsfmu_plant.fmu").is_file() else None
    if md2 is not None:
        s2 = {x.name: x.start for x in md2.modelVariables if x.causality == "parameter"}
        assert v["theta0"].start.split() == [s2[f"theta0[{k}]"] for k in (1, 2, 3)]
        assert float(v["link2.mass"].start) == float(s2["link2.mass"])


@pytest.mark.slow
def test_build_description(fmus3):
    """sources/buildDescription.xml is valid against fmpy's copy of fmi3BuildDescription.xsd."""
    import fmpy
    from lxml import etree
    xsd = Path(fmpy.__file__).parent / "schema" / "fmi3" / "fmi3BuildDescription.xsd"
    schema = etree.XMLSchema(etree.parse(str(xsd)))
    with zipfile.ZipFile(fmus3["rnsfmu_rns_controller"]) as z:
        doc = etree.fromstring(z.read("sources/buildDescription.xml"))
    assert schema.validate(doc), schema.error_log
    assert doc.find(".//PreprocessorDefinition").get("name") == "FMI3_FUNCTION_PREFIX"


@pytest.mark.slow
def test_exports_only_fmi3(fmus3, tmp_path):
    """Every fmi3 function of fmi3Functions.h is exported and nothing else; the FMI 2.0 check refuses it."""
    from rnsfmu.fmu import builder
    from rnsfmu.fmu.builder import FMI3_FUNCTIONS
    with zipfile.ZipFile(fmus3["rnsfmu_plant"]) as z:
        so = tmp_path / "p.so"
        so.write_bytes(z.read("binaries/x86_64-linux/rnsfmu_plant.so"))
    b = builder.check_binary(so, "linux64", fmi_version=3)
    exports = {e for sl in b.slices for e in sl.exports}
    assert set(FMI3_FUNCTIONS) <= exports and not any(e.startswith("fmi2") for e in exports)
    with pytest.raises(builder.BuildError, match="non-FMI symbols|does not export"):
        builder.check_binary(so, "linux64", fmi_version=2)
    header = (ROOT / "fmu_src" / "fmi3" / "fmi3Functions.h").read_text()
    declared = {ln.split()[-1].rstrip(";") for ln in header.splitlines() if ln.startswith("FMI3_Export ")}
    assert declared == set(FMI3_FUNCTIONS)


# ---------------------------------------------------------------------------------------- FMI 3.0 == FMI 2.0

@pytest.mark.slow
@pytest.mark.parametrize("name", ["study1-rns", "study1-os"])
def test_study_equals_fmi2(fmus, fmus3, tmp_path, record, name):
    """study1-rns, study1-os: every signal of the FMI 3.0 run equals the FMI 2.0 run (project runner) to 1e-12."""
    from rnsfmu.engines import run_ssp
    from rnsfmu.scenarios import load_scenario
    raw = run_ssp(load_scenario(name)).raw
    got = run_fmi3(fmus3, tmp_path, name)
    idx = {c: i for i, c in enumerate(raw.columns)}
    assert set(got) == set(raw.columns)
    worst = 0.0
    for col, x in got.items():
        ref = raw.data[:, idx[col]]
        assert len(x) == len(ref)
        worst = max(worst, float(np.max(np.abs(x - ref)) / max(1.0, float(np.max(np.abs(ref))))))
    record(f"FMI 3.0 vs FMI 2.0, {name}", {"max relative difference": worst, "rows": len(ref)})
    assert worst <= 1e-12
    theta = got["plant.theta[1]"]
    assert np.ptp(theta) > 1e-2            # the arm moves: the comparison is not of constants


# ------------------------------------------------------------------------------------------ derivatives

def _fd_jacobian(c, unknowns, knowns, x0, n_out, h=1e-6):
    J = np.zeros((n_out, len(x0)))
    kv = [v.valueReference for v in knowns]
    uv = [v.valueReference for v in unknowns]
    for j in range(len(x0)):
        cols = []
        for s in (1, -1):
            x = x0.copy()
            x[j] += s * h * max(1.0, abs(x0[j]))
            c.fmu.setFloat64(kv, list(x))
            cols.append(np.array(c.fmu.getFloat64(uv, n_out)))
        J[:, j] = (cols[0] - cols[1]) / (2 * h * max(1.0, abs(x0[j])))
    c.fmu.setFloat64(kv, list(x0))
    return J


@pytest.mark.slow
def test_directional_and_adjoint_derivatives(fmus3, tmp_path, record):
    """RNS-C at the study's start (plus a velocity): forward and reverse mode equal finite differences."""
    s, comps, ids, conns, values = _study()
    c = Comp(fmus3[ids["controller"]], "controller", tmp_path)
    try:
        c.set_parameters(values["controller"])
        c.fmu.enterInitializationMode(startTime=0.0)
        c.fmu.exitInitializationMode()
        V = c.vars
        knowns = [V["theta"], V["theta_dot"], V["f_meas"], V["x_des"], V["base_force_x"]]
        unknowns = [V["tau"], V["cond_mobility"], V["kinetic_energy"], V["F_B_x"]]
        x0 = np.concatenate([s.theta0, [0.3, -0.2, 0.1], [9.0], [0.01], [2.0]])
        c.fmu.setFloat64([v.valueReference for v in knowns], list(x0))
        nk, nu = len(x0), 3 + 3
        kv, uv = [v.valueReference for v in knowns], [v.valueReference for v in unknowns]
        Jf = np.column_stack([c.fmu.getDirectionalDerivative(uv, kv, list(np.eye(nk)[j]), nu) for j in range(nk)])
        Ja = np.vstack([c.fmu.getAdjointDerivative(uv, kv, list(np.eye(nu)[i]), nk) for i in range(nu)])
        Jd = _fd_jacobian(c, unknowns, knowns, x0, nu)
        scale = np.abs(Jd).max()
        record("RNS-C derivatives", {"|fwd - FD|/max": np.abs(Jf - Jd).max() / scale,
                                     "|adj - fwd|/max": np.abs(Ja - Jf).max() / scale})
        assert scale > 1.0 and np.count_nonzero(np.abs(Jd) > 1e-6 * scale) > nk   # a Jacobian with content
        assert np.allclose(Jf, Jd, rtol=1e-5, atol=1e-6 * scale)
        assert np.allclose(Ja, Jf, rtol=1e-12, atol=1e-12 * scale)
        # one call with a general seed: the adjoint identity w^T (J v) = (J^T w)^T v
        rng = np.random.default_rng(3)
        v, w = rng.normal(size=nk), rng.normal(size=nu)
        jv = np.array(c.fmu.getDirectionalDerivative(uv, kv, list(v), nu))
        jtw = np.array(c.fmu.getAdjointDerivative(uv, kv, list(w), nk))
        assert abs(w @ jv - jtw @ v) <= 1e-12 * scale * np.abs(v).sum() * np.abs(w).sum()
    finally:
        c.free()


@pytest.mark.slow
def test_derivatives_in_initialization_mode(fmus3, tmp_path):
    """Plant in initialization mode: d theta / d theta0 = I, d theta / d link2.mass = 0 (through init(p))."""
    c = Comp(fmus3["rnsfmu_plant"], "plant", tmp_path)
    try:
        c.fmu.enterInitializationMode(startTime=0.0)
        V = c.vars
        kv = [V["theta0"].valueReference, V["link2.mass"].valueReference]
        uv = [V["theta"].valueReference]
        J = np.column_stack([c.fmu.getDirectionalDerivative(uv, kv, list(np.eye(4)[j]), 3) for j in range(4)])
        assert np.array_equal(J, np.hstack([np.eye(3), np.zeros((3, 1))]))
        Ja = np.vstack([c.fmu.getAdjointDerivative(uv, kv, list(np.eye(3)[i]), 4) for i in range(3)])
        assert np.array_equal(Ja, J)
        c.fmu.exitInitializationMode()
        # after initialization a parameter is no known of the outputs (FMI 3.0 section 3.2.6)
        from fmpy.fmi1 import FMICallException
        with pytest.raises(FMICallException):
            c.fmu.getDirectionalDerivative(uv, kv, [1.0, 0, 0, 0], 3)
        assert "is not a Float64 input" in c.log.text()
    finally:
        c.free()


# ----------------------------------------------------------------------------------------- refused calls

@pytest.mark.slow
def test_refused_calls_are_logged(fmus3, tmp_path):
    """Usage errors return fmi3Error with a reason (loggingOn = false) and change nothing."""
    from fmpy.fmi1 import FMICallException
    c = Comp(fmus3["rnsfmu_plant"], "plant", tmp_path, loggingOn=False)
    f, V, log = c.fmu, c.vars, c.log

    def refused(fn, *args, says):
        n = len(log.messages)
        with pytest.raises(FMICallException):
            fn(*args)
        new = log.messages[n:]
        assert new and new[-1][0] == 3 and new[-1][1] == "logStatusError", new
        assert says in new[-1][2], new[-1][2]

    try:
        refused(f.doStep, 0.0, 1e-3, says="not allowed in state Instantiated")
        refused(f.getFloat64, [V["theta"].valueReference], 3, says="not allowed in state Instantiated")
        refused(f.setFloat64, [V["substep"].valueReference], [1e-9], says="outside its range")
        refused(f.setFloat64, [V["tau"].valueReference], [0.0, float("nan"), 0.0], says="is not finite")
        refused(f.setFloat64, [V["tau"].valueReference], [1.0, 2.0], says="elements")
        refused(f.setFloat64, [V["theta"].valueReference], [0.0, 0.0, 0.0], says="is an output")
        refused(f.setFloat64, [0], [1.0], says="independent variable")
        refused(f.setInt32, [V["link2.mass"].valueReference], [3], says="is of type Float64")
        refused(f.setFloat64, [10_000], [1.0], says="unknown value reference")
        f.enterInitializationMode(startTime=0.0)
        f.exitInitializationMode()
        th = f.getFloat64([V["theta"].valueReference], 3)
        assert th == pytest.approx([-0.2617993877991494, 1.0471975511965976, 1.0471975511965976], abs=0)
        refused(f.setFloat64, [V["link2.mass"].valueReference], [5.0], says="fixed parameter")
        refused(f.doStep, 0.5, 1e-3, says="differs from the FMU time")
        refused(f.doStep, 0.0, -1e-3, says="must be positive")
        refused(f.enterStepMode, says="not allowed in state StepMode")
        refused(f.getOutputDerivatives, [V["theta"].valueReference], [1], says="maxOutputDerivativeOrder")
        # nothing changed: the step goes on from t = 0 and time reads back
        f.setFloat64([V["tau"].valueReference], [1.0, 0.5, 0.2])
        assert f.doStep(0.0, 1e-3) == (False, False, False, 1e-3)
        assert f.getFloat64([0]) == [1e-3]
        assert f.getFloat64([V["theta"].valueReference], 3) != th
        # bounded work: 1e7 substeps are refused with fmi3Discard, the FMU stays at its time
        from fmpy.fmi1 import FMICallException as E
        try:
            f.doStep(1e-3, 1e3)
        except E as exc:
            assert exc.status == 2
        assert "more than 1e6 per doStep" in log.text() and f.getFloat64([0]) == [1e-3]
    finally:
        c.free()


@pytest.mark.slow
def test_step_to_non_finite_time_refused(fmus3, tmp_path):
    """Two doSteps of 1e308 s left the time at +inf (then the FMU refused its own saved state): a step whose end
    t0 + H is not a finite time after t0 is refused with fmi3Error and a logged reason, nothing changed."""
    from fmpy.fmi1 import FMICallException
    c = Comp(fmus3["rnsfmu_trajectory"], "t", tmp_path)     # no substeps: a 1e308 s step is one evaluation
    f = c.fmu
    try:
        f.enterInitializationMode(startTime=0.0)
        f.exitInitializationMode()
        f.doStep(0.0, 1e308)
        st = f.getFMUState()
        image = f.serializeFMUState(st)
        for H in (1e308, 1.0):          # overflow to +inf; below the resolution of 1e308
            n = len(c.log.messages)
            with pytest.raises(FMICallException) as e:
                f.doStep(1e308, H)
            assert e.value.status == 3 and "is not a finite time after" in c.log.messages[n][2]
        assert f.getFloat64([0]) == [1e308]
        assert f.serializeFMUState(f.getFMUState()) == image
        f.setFMUState(st)                                   # its own state is accepted
        assert f.doStep(1e308, 1e307)[3] == 1e308 + 1e307
        f.freeFMUState(st)
    finally:
        c.free()


@pytest.mark.slow
def test_instantiation_refused(fmus3, tmp_path):
    """Wrong token, event mode asked: no instance, and the logger says why."""
    import fmpy
    from fmpy.fmi3 import FMU3Slave
    path = fmus3["rnsfmu_trajectory"]
    unzip = tmp_path / "t"
    with zipfile.ZipFile(path) as z:
        z.extractall(unzip)
    md = fmpy.read_model_description(str(path))
    for kwargs, token, says in (({}, "{00000000-0000-0000-0000-000000000000}", "instantiationToken"),
                                ({"eventModeUsed": True}, md.guid, "no event mode")):
        log = Log()
        fmu = FMU3Slave(guid=token, unzipDirectory=str(unzip), modelIdentifier="rnsfmu_trajectory",
                        instanceName="t")
        with pytest.raises(Exception, match="Failed to instantiate"):
            fmu.instantiate(logMessage=log, **kwargs)
        assert says in log.text()
        fmu.freeLibrary()


@pytest.mark.slow
def test_fmu_state_round_trip(fmus3, tmp_path):
    """Get/set and serialize/deserialize an FMU state: the plant continues bit for bit; a corrupt image is refused."""
    from fmpy.fmi1 import FMICallException
    c = Comp(fmus3["rnsfmu_plant"], "plant", tmp_path)
    f, V = c.fmu, c.vars
    try:
        f.enterInitializationMode(startTime=0.0)
        f.exitInitializationMode()
        f.setFloat64([V["tau"].valueReference], [2.0, -1.0, 0.5])
        for k in range(5):
            f.doStep(k * 1e-3, 1e-3)
        state = f.getFMUState()
        blob = f.serializeFMUState(state)
        for k in range(5, 10):
            f.doStep(k * 1e-3, 1e-3)
        after = f.getFloat64([V["theta"].valueReference, V["theta_dot"].valueReference], 6)
        f.setFMUState(state)
        assert f.getFloat64([0]) == [5e-3]
        for k in range(5, 10):
            f.doStep(k * 1e-3, 1e-3)
        assert f.getFloat64([V["theta"].valueReference, V["theta_dot"].valueReference], 6) == after
        restored = f.deserializeFMUState(blob)
        f.setFMUState(restored)
        for k in range(5, 10):
            f.doStep(k * 1e-3, 1e-3)
        assert f.getFloat64([V["theta"].valueReference, V["theta_dot"].valueReference], 6) == after
        bad = bytearray(blob)
        bad[200] ^= 1
        with pytest.raises(FMICallException):
            f.deserializeFMUState(bytes(bad))
        assert "checksum mismatch" in c.log.text()
        f.freeFMUState(state)
        f.freeFMUState(restored)
    finally:
        c.free()


# ---------------------------------------------------------------------------------------------- platforms

@pytest.mark.slow
def test_cross_platform_binaries(tmp_path):
    """The trajectory FMU as FMI 3.0 for every platform this machine can build, in the FMI 3.0 folders."""
    from rnsfmu.fmu import builder
    from rnsfmu.fmu.builder import PLATFORM_TUPLES
    from rnsfmu.fmu.models import trajectory_spec
    have = builder.available_platforms()
    if have == ["linux64"]:
        pytest.skip("no cross compiler here (pip install 'rnsfmu[cross]')")
    fmu = builder.build_fmu(trajectory_spec(), FMU3_DIR.parent / "fmus3-cross", platforms=",".join(have),
                            fmi_version=3)  # cached
    with zipfile.ZipFile(fmu) as z:
        names = set(z.namelist())
        for p in have:
            for folder in PLATFORM_TUPLES[p]:
                member = f"binaries/{folder}/rnsfmu_trajectory{builder.EXTENSIONS[p]}"
                assert member in names
                out = tmp_path / folder / Path(member).name
                out.parent.mkdir(parents=True, exist_ok=True)
                out.write_bytes(z.read(member))
                builder.check_binary(out, p, fmi_version=3)


@pytest.mark.slow
def test_cli_build_fmi3(fmus3):
    """`rnsfmu build --fmi 3 --platforms linux64` names the FMI 3.0 FMUs in BUILD/fmus3 (up to date: none rebuilt)."""
    import subprocess
    import sys
    exe = Path(sys.executable).parent / "rnsfmu"
    r = subprocess.run([str(exe), "build", "--fmi", "3", "--platforms", "linux64"], capture_output=True,
                       text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert sorted(Path(x).name for x in r.stdout.split()) == sorted(f"{m}.fmu" for m in IDS)
    assert all(Path(x).parent == FMU3_DIR for x in r.stdout.split())
    assert ".ssp" not in r.stdout
    bad = subprocess.run([str(exe), "build", "--fmi", "4"], capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode != 0 and "--fmi" in bad.stderr


# ------------------------------------------------------------------------------ fmpy's simulate_fmu, toys

def _toy_enum_spec():
    from test_fmu_wrapper import osc_spec
    spec = osc_spec()
    spec.model_identifier = "toy3_osc"
    spec.extra = {"enumerations": {"n": ("Level", [("off", 0, "no forcing"), ("low", 1, "0.1 sin(3 t)"),
                                                   ("high", 2, "0.2 sin(3 t)")])}}
    return spec


@pytest.fixture(scope="module")
def toy3(tmp_path_factory):
    from rnsfmu.fmu.builder import build_fmu
    out = tmp_path_factory.mktemp("fmi3_toys")
    spec = _toy_enum_spec()
    return {"2": build_fmu(spec, out / "v2"), "3": build_fmu(spec, out / "v3", fmi_version=3)}


@pytest.mark.slow
def test_simulate_fmu_equals_fmi2(fmus, fmus3, toy3):
    """fmpy.simulate_fmu runs the FMI 3.0 FMUs (the trajectory, a toy with an Enumeration parameter set
    through start_values) and gives the FMI 2.0 FMU's results, bit for bit."""
    import fmpy
    for f2, f3, start in ((fmus["rnsfmu_trajectory"], fmus3["rnsfmu_trajectory"], {}),
                          (toy3["2"], toy3["3"], {"n": 1, "k": 3.0})):
        r2 = fmpy.simulate_fmu(str(f2), stop_time=2.0, output_interval=0.01, start_values=start)
        r3 = fmpy.simulate_fmu(str(f3), stop_time=2.0, output_interval=0.01, start_values=start)
        assert r2.dtype.names == r3.dtype.names and len(r2) == len(r3) == 201
        for name in r2.dtype.names:
            assert np.array_equal(r2[name], r3[name]), name
        assert np.ptp(r3[r3.dtype.names[1]]) > 1e-3
    # the trajectory as an algebraic Model Exchange block gives the same outputs
    me = fmpy.simulate_fmu(str(fmus3["rnsfmu_trajectory"]), fmi_type="ModelExchange", stop_time=2.0,
                           output_interval=0.01)
    cs = fmpy.simulate_fmu(str(fmus3["rnsfmu_trajectory"]), stop_time=2.0, output_interval=0.01)
    for name in cs.dtype.names:
        assert np.allclose(me[name], cs[name], rtol=0, atol=1e-12), name


def test_enumeration_and_types(toy3, tmp_path):
    """An Enumeration option: EnumerationType with its items, set with fmi3SetInt64 within the items only."""
    import fmpy
    from fmpy.fmi1 import FMICallException
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(toy3["3"])) == []
    with zipfile.ZipFile(toy3["3"]) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    et = root.find("TypeDefinitions/EnumerationType")
    assert et.get("name") == "Level" and [i.get("name") for i in et] == ["off", "low", "high"]
    n = root.find("ModelVariables/Enumeration[@name='n']")
    assert (n.get("declaredType"), n.get("min"), n.get("max"), n.get("start")) == ("Level", "0", "2", "2")
    assert root.find("ModelVariables/Boolean[@name='on']").get("start") == "true"
    c = Comp(toy3["3"], "toy", tmp_path)
    try:
        V = c.vars
        c.fmu.setInt64([V["n"].valueReference], [0])
        with pytest.raises(FMICallException):
            c.fmu.setInt64([V["n"].valueReference], [3])
        assert "outside its range" in c.log.text()
        with pytest.raises(FMICallException):
            c.fmu.setInt32([V["n"].valueReference], [1])
        assert "is of type Enumeration" in c.log.text()
        c.fmu.setBoolean([V["on"].valueReference], [False])
        c.fmu.enterInitializationMode(startTime=0.0)
        c.fmu.exitInitializationMode()
        assert c.fmu.getInt64([V["n"].valueReference]) == [0]
        assert c.fmu.getBoolean([V["on"].valueReference]) == [False]
    finally:
        c.free()
    md = fmpy.read_model_description(str(toy3["3"]), validate=True)
    assert md.typeDefinitions[0].name == "Level"


# ------------------------------------------------------------------------------------------ source FMUs

MAIN_C = r"""
#include <stdio.h>
#include <stdarg.h>
#define FMI3_FUNCTION_PREFIX rnsfmu_plant_
#include "fmi3Functions.h"
/* (FMI3_FUNCTION_PREFIX stays defined: the names expand where used) the trajectory's functions, declared by hand */
extern fmi3Instance rnsfmu_trajectory_fmi3InstantiateCoSimulation(fmi3String, fmi3String, fmi3String, fmi3Boolean,
    fmi3Boolean, fmi3Boolean, fmi3Boolean, const fmi3ValueReference[], size_t, fmi3InstanceEnvironment,
    fmi3LogMessageCallback, fmi3IntermediateUpdateCallback);
extern fmi3Status rnsfmu_trajectory_fmi3EnterInitializationMode(fmi3Instance, fmi3Boolean, fmi3Float64, fmi3Float64,
    fmi3Boolean, fmi3Float64);
extern fmi3Status rnsfmu_trajectory_fmi3ExitInitializationMode(fmi3Instance);
extern fmi3Status rnsfmu_trajectory_fmi3DoStep(fmi3Instance, fmi3Float64, fmi3Float64, fmi3Boolean, fmi3Boolean *,
    fmi3Boolean *, fmi3Boolean *, fmi3Float64 *);
extern fmi3Status rnsfmu_trajectory_fmi3GetFloat64(fmi3Instance, const fmi3ValueReference[], size_t, fmi3Float64[],
    size_t);
extern void rnsfmu_trajectory_fmi3FreeInstance(fmi3Instance);

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    (void)env;
    fprintf(stderr, "[%d %s] %s\n", (int)status, category, message);
}

int main(void)
{
    fmi3Boolean e, term, early;
    fmi3Float64 last, th[3], xd;
    const fmi3ValueReference vr_theta = VR_THETA, vr_tau = VR_TAU, vr_xdes = VR_XDES;
    const fmi3Float64 tau[3] = {2.0, -1.0, 0.5};
    int k;
    fmi3Instance p = fmi3InstantiateCoSimulation("p", TOKEN_P, NULL, fmi3False, fmi3False, fmi3False, fmi3False,
                                                 NULL, 0, NULL, logger, NULL);
    fmi3Instance t = rnsfmu_trajectory_fmi3InstantiateCoSimulation("t", TOKEN_T, NULL, fmi3False, fmi3False,
                                                 fmi3False, fmi3False, NULL, 0, NULL, logger, NULL);
    if (!p || !t) return 1;
    if (fmi3EnterInitializationMode(p, fmi3False, 0.0, 0.0, fmi3False, 0.0) ||
        fmi3ExitInitializationMode(p) ||
        rnsfmu_trajectory_fmi3EnterInitializationMode(t, fmi3False, 0.0, 0.0, fmi3False, 0.0) ||
        rnsfmu_trajectory_fmi3ExitInitializationMode(t) || fmi3SetFloat64(p, &vr_tau, 1, tau, 3))
        return 2;
    for (k = 0; k < 100; k++)
        if (fmi3DoStep(p, k * 1e-2, 1e-2, fmi3True, &e, &term, &early, &last) ||
            rnsfmu_trajectory_fmi3DoStep(t, k * 1e-2, 1e-2, fmi3True, &e, &term, &early, &last))
            return 3;
    if (fmi3GetFloat64(p, &vr_theta, 1, th, 3) || rnsfmu_trajectory_fmi3GetFloat64(t, &vr_xdes, 1, &xd, 1))
        return 4;
    printf("%.17g %.17g %.17g %.17g\n", th[0], th[1], th[2], xd);
    /* refused calls: each must return fmi3Error (and be logged), none may touch memory it must not */
    {
        fmi3Float64 two[2], back[3];
        fmi3FMUState st = NULL, st2 = NULL;
        size_t n = 0;
        fmi3Byte buf[4096];
        const fmi3ValueReference bad = 999999u;
        if (fmi3GetFloat64(p, &vr_theta, 1, two, 2) != fmi3Error) return 5;       /* nValues */
        if (fmi3GetFloat64(p, &bad, 1, two, 1) != fmi3Error) return 6;           /* unknown vr */
        if (fmi3GetFloat64(p, NULL, 1, two, 1) != fmi3Error) return 7;           /* NULL */
        if (fmi3SetFloat64(p, &vr_theta, 1, tau, 3) != fmi3Error) return 8;      /* an output */
        if (fmi3EnterInitializationMode(p, fmi3False, 0.0, 0.0, fmi3False, 0.0) != fmi3Error) return 9;
        if (fmi3DoStep(p, 0.5, 1e-2, fmi3True, &e, &term, &early, &last) != fmi3Error) return 10;
        if (fmi3SetContinuousStates(p, tau, 3) != fmi3Error) return 11;           /* ME call on CS */
        if (fmi3DoStep(NULL, 1.0, 1e-2, fmi3True, &e, &term, &early, &last) != fmi3Error) return 12;
        /* FMU state: serialize, step on, deserialize, restore: theta back to the saved value */
        if (fmi3GetFMUState(p, &st) || fmi3SerializedFMUStateSize(p, st, &n) || n > sizeof buf ||
            fmi3SerializeFMUState(p, st, buf, n))
            return 13;
        if (fmi3SerializeFMUState(p, st, buf, n - 1) != fmi3Error) return 14;   /* too small */
        if (fmi3DoStep(p, 1.0, 1e-2, fmi3True, &e, &term, &early, &last)) return 15;
        if (fmi3DeserializeFMUState(p, buf, n - 8, &st2) != fmi3Error) return 16; /* truncated */
        if (fmi3DeserializeFMUState(p, buf, n, &st2) || fmi3SetFMUState(p, st2) ||
            fmi3GetFloat64(p, &vr_theta, 1, back, 3))
            return 17;
        if (back[0] != th[0] || back[1] != th[1] || back[2] != th[2]) return 18;
        if (fmi3FreeFMUState(p, &st)) return 19;   /* st2 is freed with the instance */
    }
    fmi3FreeInstance(p);
    rnsfmu_trajectory_fmi3FreeInstance(t);
    return 0;
}
"""


SAN = ["-fsanitize=address,undefined,float-cast-overflow", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer",
       "-g"]
SAN_GENERATED = SAN + ["-fno-sanitize=alignment,null,pointer-overflow,object-size"]   # as tests/test_fuzz.py


@pytest.mark.slow
@pytest.mark.parametrize("sanitize", [False, True], ids=["plain", "asan-ubsan"])
def test_source_fmus_link_together(fmus3, tmp_path, sanitize):
    """The plant's and the trajectory's sources/, compiled as their buildDescription.xml says
    (FMI3_FUNCTION_PREFIX), link into one program whose results equal the binaries' through fmpy; refused
    calls (nValues, unknown VR, NULL, an output set, out of order, wrong time, ME on CS, short buffers,
    truncated images) return fmi3Error and an FMU state round trip restores theta; under ASan/UBSan with no
    report (leaks included: the open FMU state is freed with its instance)."""
    import os
    import subprocess
    import fmpy
    if shutil.which("gcc") is None:
        pytest.skip("needs gcc")
    if sanitize:
        probe = tmp_path / "probe.c"
        probe.write_text("int main(void) { return 0; }\n")
        if subprocess.run(["gcc", *SAN, str(probe), "-o", str(tmp_path / "probe")], capture_output=True).returncode:
            pytest.skip("gcc without the address/undefined sanitizers")
    objs, tokens, vr = [], {}, {}
    for mid in ("rnsfmu_plant", "rnsfmu_trajectory"):
        src = tmp_path / mid
        with zipfile.ZipFile(fmus3[mid]) as z:
            for n in z.namelist():
                if n.startswith("sources/"):
                    (src / Path(n).name).parent.mkdir(parents=True, exist_ok=True)
                    (src / Path(n).name).write_bytes(z.read(n))
        bd = ET.parse(src / "buildDescription.xml").getroot()
        md = fmpy.read_model_description(str(fmus3[mid]))
        tokens[mid] = md.guid
        vr.update({f"{mid}.{v.name}": v.valueReference for v in md.modelVariables})
        macro = bd.find(".//PreprocessorDefinition")
        for f in bd.iter("SourceFile"):
            o = tmp_path / f"{mid}_{Path(f.get('name')).stem}.o"
            san = (SAN if f.get("name") in ("cosimulation.c", "fmi3Functions.c") else SAN_GENERATED) if sanitize else []
            subprocess.run(["gcc", "-std=c99", "-O1", *san, "-c", f"-D{macro.get('name')}={macro.get('value')}",
                            "-I", str(src), str(src / f.get("name")), "-o", str(o)], check=True)
            objs.append(str(o))
    main = tmp_path / "main.c"
    main.write_text(MAIN_C)
    defs = [f"-DTOKEN_P=\"{tokens['rnsfmu_plant']}\"", f"-DTOKEN_T=\"{tokens['rnsfmu_trajectory']}\"",
            f"-DVR_THETA={vr['rnsfmu_plant.theta']}", f"-DVR_TAU={vr['rnsfmu_plant.tau']}",
            f"-DVR_XDES={vr['rnsfmu_trajectory.x_des']}"]
    exe = tmp_path / "master"
    subprocess.run(["gcc", "-std=c99", *(SAN if sanitize else []), *defs, "-I", str(tmp_path / "rnsfmu_plant"),
                    str(main), *objs, "-lm", "-o", str(exe)], check=True)
    env = dict(os.environ, ASAN_OPTIONS="detect_leaks=1:halt_on_error=1", UBSAN_OPTIONS="halt_on_error=1")
    run = subprocess.run([str(exe)], capture_output=True, text=True, env=env)
    assert run.returncode == 0, (run.returncode, run.stderr[-3000:])
    assert "Sanitizer" not in run.stderr and "runtime error" not in run.stderr, run.stderr[-3000:]
    # every refusal logged with its reason, but the one on a NULL instance (which has no logger)
    assert run.stderr.count("[3 logStatusError]") == 9, run.stderr
    got = [float(x) for x in run.stdout.split()]
    # the same through the shared libraries
    p = Comp(fmus3["rnsfmu_plant"], "p", tmp_path / "u")
    t = Comp(fmus3["rnsfmu_trajectory"], "t", tmp_path / "u")
    try:
        for c in (p, t):
            c.fmu.enterInitializationMode(startTime=0.0)
            c.fmu.exitInitializationMode()
        p.fmu.setFloat64([p.vars["tau"].valueReference], [2.0, -1.0, 0.5])
        for k in range(100):
            p.fmu.doStep(k * 1e-2, 1e-2)
            t.fmu.doStep(k * 1e-2, 1e-2)
        want = p.fmu.getFloat64([p.vars["theta"].valueReference], 3) + t.fmu.getFloat64([t.vars["x_des"].valueReference])
    finally:
        p.free()
        t.free()
    assert np.allclose(got, want, rtol=1e-12, atol=1e-12) and abs(got[3]) > 1e-3


# --------------------------------------------------------------------------------------- Model Exchange

class MeComp(Comp):
    """One FMI 3.0 FMU as a Model Exchange instance (fmpy's FMU3Model)."""

    def __init__(self, path, name, tmp, log=None):
        import fmpy
        from fmpy.fmi3 import FMU3Model
        self.md = fmpy.read_model_description(str(path), validate=True)
        unzip = Path(tmp) / name
        with zipfile.ZipFile(path) as z:
            z.extractall(unzip)
        self.log = log or Log()
        self.fmu = FMU3Model(guid=self.md.guid, unzipDirectory=str(unzip),
                             modelIdentifier=self.md.modelExchange.modelIdentifier, instanceName=name)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.fmu.instantiate(logMessage=self.log)

    def set_x(self, x):
        from fmpy.fmi3 import fmi3Float64
        self.fmu.setContinuousStates((fmi3Float64 * len(x))(*x), len(x))

    def xdot(self, n):
        from fmpy.fmi3 import fmi3Float64
        d = (fmi3Float64 * n)()
        self.fmu.getContinuousStateDerivatives(d, n)
        return np.array(d)


@pytest.mark.slow
def test_me_interface_in_the_description(fmus3):
    """The plant offers ME and CS; its states are the arrays theta, theta_dot with der() arrays; the
    controllers and the trajectory are algebraic ME blocks (no states)."""
    import fmpy
    md = fmpy.read_model_description(str(fmus3["rnsfmu_plant"]), validate=True)
    v = {x.name: x for x in md.modelVariables}
    assert md.modelExchange is not None and md.coSimulation is not None
    ders = [(d.variable.name, d.variable.derivative.name) for d in md.derivatives]
    assert ders == [("der(theta)", "theta"), ("der(theta_dot)", "theta_dot")]
    assert [d.start for d in v["der(theta_dot)"].dimensions] == [3] and v["der(theta_dot)"].unit == "rad/s2"
    for mid in ("rnsfmu_rns_controller", "rnsfmu_trajectory"):
        md = fmpy.read_model_description(str(fmus3[mid]), validate=True)
        assert md.modelExchange is not None and md.derivatives == []


@pytest.mark.slow
def test_me_plant_equals_cs(fmus3, record):
    """fmpy's ME simulation (CVode, rtol 1e-10) of the FMI 3.0 plant equals its CS run (RK4, 0.1 ms substeps)
    under the same torque to the integrator's tolerance."""
    import fmpy
    kw = dict(stop_time=1.0, output_interval=0.01, start_values={"tau": [2.0, -1.0, 0.5]},
              output=["theta", "theta_dot"])
    me = fmpy.simulate_fmu(str(fmus3["rnsfmu_plant"]), fmi_type="ModelExchange", solver="CVode",
                           relative_tolerance=1e-10, **kw)
    cs = fmpy.simulate_fmu(str(fmus3["rnsfmu_plant"]), fmi_type="CoSimulation", **kw)
    assert len(me) == len(cs) == 101
    err = max(float(np.abs(me[n] - cs[n]).max()) for n in ("theta", "theta_dot"))
    record("FMI 3.0 plant ME vs CS", {"max |difference|": err})
    assert np.ptp(cs["theta"][:, 0]) > 0.1 and err < 1e-7


@pytest.mark.slow
def test_me_derivatives(fmus3, tmp_path, record):
    """Plant, Continuous-Time Mode: der(theta) = theta_dot exactly; the directional derivatives of
    der(theta_dot) w.r.t. (theta, theta_dot, tau) equal finite differences, the adjoints their transpose."""
    c = MeComp(fmus3["rnsfmu_plant"], "plant", tmp_path)
    V, f = c.vars, c.fmu
    try:
        f.enterInitializationMode(startTime=0.0)
        f.exitInitializationMode()
        f.updateDiscreteStates()
        f.enterContinuousTimeMode()
        x0 = np.array([-0.2, 1.0, 1.1, 0.3, -0.2, 0.4])
        tau0 = np.array([2.0, -1.0, 0.5])
        c.set_x(x0)
        f.setFloat64([V["tau"].valueReference], list(tau0))
        kv = [V["theta"].valueReference, V["theta_dot"].valueReference, V["tau"].valueReference]
        uv = [V["der(theta)"].valueReference, V["der(theta_dot)"].valueReference]
        Jf = np.column_stack([f.getDirectionalDerivative(uv, kv, list(np.eye(9)[j]), 6) for j in range(9)])
        Ja = np.vstack([f.getAdjointDerivative(uv, kv, list(np.eye(6)[i]), 9) for i in range(6)])
        assert np.array_equal(Jf[:3], np.hstack([np.zeros((3, 3)), np.eye(3), np.zeros((3, 3))]))
        Jd = np.zeros((6, 9))
        h = 1e-6
        for j in range(9):
            cols = []
            for sgn in (1, -1):
                z = np.concatenate([x0, tau0])
                z[j] += sgn * h
                c.set_x(z[:6])
                f.setFloat64([V["tau"].valueReference], list(z[6:]))
                cols.append(c.xdot(6))
            Jd[:, j] = (cols[0] - cols[1]) / (2 * h)
        scale = np.abs(Jd).max()
        record("FMI 3.0 ME derivatives", {"|fwd - FD|/max": np.abs(Jf - Jd).max() / scale,
                                          "|adj - fwd|/max": np.abs(Ja - Jf).max() / scale})
        assert np.count_nonzero(np.abs(Jd[3:]) > 1e-6 * scale) > 9
        assert np.allclose(Jf, Jd, rtol=1e-5, atol=1e-6 * scale)
        assert np.allclose(Ja, Jf, rtol=1e-12, atol=1e-12 * scale)
    finally:
        c.free()


@pytest.mark.slow
def test_me_call_sequence(fmus3, tmp_path):
    """ME state machine: the held torque (base_force) changes only at an event (fmi3UpdateDiscreteStates);
    calls of the other interface, states set outside Continuous-Time Mode, parameters set in it, are refused."""
    from fmpy.fmi1 import FMICallException
    c = MeComp(fmus3["rnsfmu_plant"], "plant", tmp_path)
    V, f, log = c.vars, c.fmu, c.log

    def refused(fn, *args, says):
        with pytest.raises(FMICallException):
            fn(*args)
        assert says in log.messages[-1][2], log.messages[-1][2]

    try:
        f.enterInitializationMode(startTime=0.0)
        f.exitInitializationMode()
        refused(f.fmi3DoStep, f.component, 0.0, 1e-3, True, None, None, None, None,
                says="a Co-Simulation function, but this instance is Model Exchange")
        refused(c.set_x, [0.0] * 6, says="not allowed in state EventMode")
        f.updateDiscreteStates()
        f.enterContinuousTimeMode()
        bf = [V["base_force_x"].valueReference, V["base_force_z"].valueReference]
        before = f.getFloat64(bf)
        f.setFloat64([V["tau"].valueReference], [5.0, 0.0, 0.0])
        assert f.getFloat64(bf) == before          # the torque held is a discrete state
        refused(f.setFloat64, [V["damping.max"].valueReference] if "damping.max" in V else
                [V["surface.stiffness"].valueReference] if "surface.stiffness" in V else [V["substep"].valueReference],
                [1e-3], says="parameter")
        f.setTime(0.01)
        f.enterEventMode()
        f.updateDiscreteStates()
        assert f.getFloat64(bf) != before
        assert c.fmu.getNumberOfContinuousStates() == 6 and c.fmu.getNumberOfEventIndicators() == 0
    finally:
        c.free()
    cs = Comp(fmus3["rnsfmu_plant"], "cs", tmp_path / "cs")
    try:
        cs.fmu.enterInitializationMode(startTime=0.0)
        cs.fmu.exitInitializationMode()
        with pytest.raises(FMICallException):
            cs.fmu.fmi3SetTime(cs.fmu.component, 0.5)
        assert "a Model Exchange function, but this instance is Co-Simulation" in cs.log.text()
    finally:
        cs.free()


@pytest.mark.slow
def test_build_key_has_the_version(fmus3):
    """The FMI 3.0 build key differs from the FMI 2.0 one of the same spec; an unchanged FMU is not rebuilt."""
    from rnsfmu.fmu import builder
    from rnsfmu.fmu.models import trajectory_spec
    spec = trajectory_spec()
    assert builder.input_hash(spec, "-O2", fmi_version=3) != builder.input_hash(spec, "-O2")
    before = fmus3["rnsfmu_trajectory"].stat().st_mtime_ns
    assert builder.build_fmu(spec, FMU3_DIR, fmi_version=3) == fmus3["rnsfmu_trajectory"]
    assert fmus3["rnsfmu_trajectory"].stat().st_mtime_ns == before
    with pytest.raises(builder.BuildError, match="2 or 3"):
        builder.build_fmu(spec, FMU3_DIR, fmi_version=1)
