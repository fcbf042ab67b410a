"""Tests of the generic FMU machinery (rnsfmu.fmu) on toy specs built here.

Three toy FMUs, built once per session:

* ``toy_osc``: 2-state damped oscillator (RK2 substeps of at most ``h_max``), one
  input, tunable and fixed Real parameters, an Integer and a Boolean parameter,
  a feedthrough output;
* ``toy_feed``: stateless (n_states = 0) feedthrough;
* ``toy_log``: 1 state, x' = log(u), one substep per doStep; u = 0 makes the
  model produce -inf (model failure path).

The FMUs are driven through fmpy (``simulate_fmu`` and the ctypes-level
``FMU2Slave``) and compared with the CasADi functions iterated in Python.
"""
from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
import zipfile
from ctypes import byref
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy import extract, read_model_description, simulate_fmu  # noqa: E402
from fmpy.fmi1 import FMICallException, calloc, free  # noqa: E402
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE,  # noqa: E402
                       fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                       fmi2CallbackLoggerTYPE, fmi2CoSimulation, fmi2ModelExchange)
from fmpy.logging import addLoggerProxy  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from rnsfmu.fmu import FmuSpec, Variable, build_fmu, compile_sources  # noqa: E402

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

ERROR = 3


# ------------------------------------------------------------------ toy specs

def osc_spec() -> FmuSpec:
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 5)
    t, h = ca.SX.sym("t"), ca.SX.sym("h")
    k, c, n, on = p[0], p[1], p[3], p[4]

    def f(x):
        return ca.vertcat(x[1], -k * x[0] - c * x[1] + on * u[0] + 0.1 * n * ca.sin(3 * t))

    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    return FmuSpec(
        model_identifier="toy_osc", description="Damped oscillator (toy)",
        parameters=[
            Variable("k", 4.0, "N/m", "stiffness", variability="tunable"),
            Variable("c", 0.3, "N.s/m", "damping", variability="fixed"),
            Variable("h_max", 0.002, "s", "largest substep", variability="tunable"),
            Variable("n", 2, "", "forcing amplitude level", type="Integer", variability="tunable"),
            Variable("on", True, "", "input switch", type="Boolean", variability="fixed"),
        ],
        inputs=[Variable("F", 0.5, "N", "force")],
        outputs=[Variable("q", None, "m", "position"),
                 Variable("v_plus", None, "m/s", "velocity plus feedthrough"),
                 Variable("E", None, "J", "spring energy")],
        n_states=2,
        init=ca.Function("init", [p], [ca.vertcat(1.0 / k, 0.0)]),
        step=ca.Function("step", [x, u, p, t, h], [x + h * k2]),
        output=ca.Function("output", [x, u, p, t],
                           [ca.vertcat(x[0], x[1] + 2 * c * u[0], 0.5 * k * x[0] ** 2)]),
        substep_parameter="h_max")


def feed_spec() -> FmuSpec:
    x, u, p, t = ca.SX.sym("x", 0), ca.SX.sym("u", 2), ca.SX.sym("p", 1), ca.SX.sym("t")
    h = ca.SX.sym("h")
    return FmuSpec(
        model_identifier="toy_feed", description="Stateless feedthrough (toy)",
        parameters=[Variable("gain", 2.0, "1", "gain", variability="tunable")],
        inputs=[Variable("a[1]", 1.0, "rad", "first angle"),
                Variable("a[2]", -0.5, "rad", "second angle")],
        outputs=[Variable("y[1]", None, "rad", "gain times sin(a1) a2"),
                 Variable("y[2]", None, "rad/s", "gain times a2 + t"),
                 Variable("y[3]", None, "rad", "constant")],
        n_states=0,
        init=ca.Function("init", [p], [ca.SX(0, 1)]),
        step=ca.Function("step", [x, u, p, t, h], [ca.SX(0, 1)]),
        output=ca.Function("output", [x, u, p, t],
                           [ca.vertcat(p[0] * ca.sin(u[0]) * u[1], p[0] * u[1] + t, 1.5)]))


def log_spec() -> FmuSpec:
    x, u, p, t, h = (ca.SX.sym(n, s) for n, s in (("x", 1), ("u", 1), ("p", 1), ("t", 1), ("h", 1)))
    return FmuSpec(
        model_identifier="toy_log", description="x' = log(u) (toy)",
        parameters=[Variable("x0", 1.0, "m", "initial state", variability="fixed")],
        inputs=[Variable("u", 2.0, "1", "argument of log")],
        outputs=[Variable("x", None, "m", "state")],
        n_states=1,
        init=ca.Function("init", [p], [p]),
        step=ca.Function("step", [x, u, p, t, h], [x + h * ca.log(u)]),
        output=ca.Function("output", [x, u, p, t], [x]))


SPECS = {"osc": osc_spec, "feed": feed_spec, "log": log_spec}


class Built:
    def __init__(self, spec: FmuSpec, fmu: Path, unzip: Path):
        self.spec, self.fmu, self.unzip = spec, fmu, unzip
        self.md = read_model_description(str(fmu))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.params = [v.name for v in spec.parameters]
        self.inputs = [v.name for v in spec.inputs]
        self.outputs = [v.name for v in spec.outputs]


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmus")
    built = {}
    for key, make in SPECS.items():
        spec = make()
        fmu = build_fmu(spec, out)
        built[key] = Built(spec, fmu, Path(extract(str(fmu), str(out / f"{key}_unzipped"))))
    return built


# ------------------------------------------------------------------- helpers

# fmpy's logger proxy (which formats the variadic message) keeps ONE Python
# logger per process, so all instances share this callback; messages are
# routed by the instance name the FMU passes to every log call.
_SINKS: dict[str, list] = {}


def _log(env, name, status, category, message):
    _SINKS.setdefault(name.decode(), []).append((status, category.decode(), message.decode()))


CALLBACKS = fmi2CallbackFunctions()
CALLBACKS.logger = fmi2CallbackLoggerTYPE(_log)
CALLBACKS.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
CALLBACKS.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
addLoggerProxy(byref(CALLBACKS))
_KEEP: list = []


def live_logger_proxy(log=_log) -> None:
    """Point fmpy's logger proxy at a live Python logger (``_log`` unless given).

    fmpy's native proxy (fmpy.logging.addLoggerProxy) keeps ONE Python logger per process,
    the last one registered, for every callback structure it proxies (fmpy's default
    callbacks included). Code that registers another (ssp/runner.py's simulate does, with
    callbacks local to the call; fmpy's simulate_fmu too) takes the messages of CALLBACKS'
    instances away from _SINKS, or leaves the proxy dangling once it is freed: the next
    message through the proxy calls freed memory (SIGILL). Which test ran before in this
    process depends on the order (pytest-xdist gives each worker its own), so every test
    of the modules that read the log points the proxy here first (the autouse fixtures).
    A fresh structure each time: registering one twice would make the proxy call itself."""
    cb = fmi2CallbackFunctions()
    fn = fmi2CallbackLoggerTYPE(log)
    cb.logger = fn
    addLoggerProxy(byref(cb))
    _KEEP.append((cb, fn))


@pytest.fixture(autouse=True)
def _live_proxy():
    live_logger_proxy()


class Slave:
    """FMU2Slave whose log messages are kept in self.messages."""
    _count = 0

    def __init__(self, b: Built, name: str = "inst", unzip: Path | None = None, logging=True):
        Slave._count += 1
        name = f"{name}-{Slave._count}"
        self.b = b
        self.messages: list[tuple[int, str, str]] = _SINKS.setdefault(name, [])
        self.fmu = FMU2Slave(guid=b.md.guid, unzipDirectory=str(unzip or b.unzip),
                             modelIdentifier=b.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate(callbacks=CALLBACKS, loggingOn=logging)

    def start(self, params=None, inputs=None, t0=0.0):
        f = self.fmu
        f.setupExperiment(startTime=t0)
        self.set(params or {})
        self.set(inputs or {})
        f.enterInitializationMode()
        f.exitInitializationMode()
        return self

    def set(self, values: dict):
        for name, value in values.items():
            typ = self.type(name)
            vr = [self.b.vr[name]]
            {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
             "Boolean": self.fmu.setBoolean}[typ](vr, [value])

    def type(self, name):
        return next(v.type for v in self.b.md.modelVariables if v.name == name)

    def y(self):
        return self.fmu.getReal([self.b.vr[n] for n in self.b.outputs])

    def expect_error(self, fn, *args, reason: str):
        """fn(*args) must fail with fmi2Error and log a message containing reason."""
        self.messages.clear()
        with pytest.raises(FMICallException) as e:
            fn(*args)
        assert e.value.status == ERROR, e.value
        text = " | ".join(m for _, _, m in self.messages)
        assert reason in text, f"{reason!r} not in log: {text!r}"
        assert any(s == ERROR for s, _, _ in self.messages)

    def close(self):
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()


def start_vector(vs):
    return [float(v.start) for v in vs]


def reference(spec: FmuSpec, p: list[float], schedule, t0=0.0):
    """Iterate the CasADi functions as the wrapper does.

    schedule: list of (H, u, p_or_None) applied in order; returns the outputs
    at t0 and after each step (output with the u of the step just taken)."""
    p = list(p)
    x = spec.init(p)
    u0 = schedule[0][1] if schedule else start_vector(spec.inputs)
    ys = [np.array(spec.output(x, u0, p, t0)).ravel()]
    names = [v.name for v in spec.parameters]
    t = t0
    for H, u, p_new in schedule:
        if p_new:
            for name, value in p_new.items():
                p[names.index(name)] = float(value)
        if spec.substep_parameter:
            hmax = p[names.index(spec.substep_parameter)]
            n = max(1, math.ceil(H / hmax - 1e-9))
        else:
            n = 1
        h = H / n
        for k in range(n):
            if spec.n_states:
                x = spec.step(x, u, p, t + k * h, h)
        t = t + H
        ys.append(np.array(spec.output(x, u, p, t)).ravel())
    return np.array(ys)


def run_slave(s: Slave, schedule, t0=0.0):
    ys = [s.y()]
    t = t0
    for H, u, p_new in schedule:
        s.set(dict(zip(s.b.inputs, u)))
        if p_new:
            s.set(p_new)
        s.fmu.doStep(t, H)
        t += H
        ys.append(s.y())
    return np.array(ys), t


OSC_SCHEDULE = [(0.01, [0.5], None), (0.0037, [0.5], None), (0.02, [-0.2], {"k": 5.5}),
                (0.00051, [1.0], None), (0.013, [1.0], {"h_max": 0.001}), (0.05, [0.0], None),
                (0.002, [0.3], None), (0.0111, [0.3], {"n": 3})]


# ------------------------------------------------------------------ validity

@pytest.mark.parametrize("key", list(SPECS))
def test_validate_fmu(fmus, key):
    assert validate_fmu(str(fmus[key].fmu)) == []


def _fmutool(fmu: Path) -> subprocess.CompletedProcess:
    exe = shutil.which("fmutool") or str(Path(sys.executable).parent / "fmutool")
    return subprocess.run([exe, "-input", str(fmu), "-check"], capture_output=True, text=True)


def test_fmutool_check(fmus, tmp_path):
    for key in ("osc", "feed"):
        r = _fmutool(fmus[key].fmu)
        out = r.stdout + r.stderr
        assert r.returncode == 0, out
        assert "No semantic error" in out and "compliant with FMI-2.0" in out, out
    # the check is real: a broken modelDescription (an output given a start
    # value while initial="calculated", and an undeclared unit) fails it
    bad = tmp_path / "bad.fmu"
    with zipfile.ZipFile(fmus["osc"].fmu) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'<Real unit="J" />', b'<Real unit="J" start="1.0" />')
            zout.writestr(item, data)
    r = _fmutool(bad)
    assert r.returncode != 0, r.stdout + r.stderr
    assert validate_fmu(str(bad)) != []


def test_model_description(fmus):
    md = fmus["osc"].md
    cs = md.coSimulation
    assert md.fmiVersion == "2.0" and md.generationTool == "rnsfmu"
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate and cs.providesDirectionalDerivative
    assert cs.canHandleVariableCommunicationStepSize and not cs.canBeInstantiatedOnlyOncePerProcess
    sources = md.buildConfigurations[0].sourceFileSets[0].sourceFiles
    assert set(sources) == {"cosimulation.c", "fmi2Functions.c", "toy_osc_model.c", "toy_osc_model_ad.c"}
    by = {v.name: v for v in md.modelVariables}
    assert (by["c"].causality, by["c"].variability, by["c"].initial) == ("parameter", "fixed", "exact")
    assert by["n"].type == "Integer" and by["on"].type == "Boolean"
    assert by["F"].causality == "input" and by["q"].initial == "calculated"
    deps = {u.variable.name: sorted(d.name for d in u.dependencies) for u in md.outputs}
    assert deps == {"q": [], "v_plus": ["F"], "E": []}
    init = {u.variable.name: sorted(d.name for d in u.dependencies) for u in md.initialUnknowns}
    assert init == {"q": ["k"], "v_plus": ["F", "c"], "E": ["k"]}
    feed = {u.variable.name: sorted(d.name for d in u.dependencies) for u in fmus["feed"].md.outputs}
    assert feed == {"y[1]": ["a[1]", "a[2]"], "y[2]": ["a[2]"], "y[3]": []}
    units = {u.name: u.baseUnit for u in md.unitDefinitions}
    assert (units["N.s/m"].kg, units["N.s/m"].s, units["N.s/m"].m) == (1, -1, 0)


def test_rebuild_is_skipped(fmus, tmp_path):
    b = fmus["osc"]
    before = b.fmu.stat().st_mtime_ns
    assert build_fmu(osc_spec(), b.fmu.parent) == b.fmu
    assert b.fmu.stat().st_mtime_ns == before


def test_unknown_unit_fails_loudly(tmp_path):
    spec = feed_spec()
    spec.parameters = [Variable("gain", 2.0, "furlong", "gain", variability="tunable")]
    with pytest.raises(ValueError, match="furlong"):
        build_fmu(spec, tmp_path)


# ------------------------------------------------------------- numerical

def test_simulate_fmu_matches_casadi(fmus):
    b = fmus["osc"]
    start = {"k": 5.0, "h_max": 0.0015}
    res = simulate_fmu(str(b.fmu), stop_time=0.2, output_interval=0.01,
                       start_values={**start, "F": 0.7}, output=b.outputs)
    p = start_vector(b.spec.parameters)
    p[0], p[2] = 5.0, 0.0015
    times = res["time"]
    schedule = [(t1 - t0, [0.7], None) for t0, t1 in zip(times[:-1], times[1:])]
    ref = reference(b.spec, p, schedule)
    got = np.array([list(r)[1:] for r in res])
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("key", ["osc", "feed", "log"])
def test_variable_steps_match_casadi(fmus, key):
    b = fmus[key]
    if key == "osc":
        schedule = OSC_SCHEDULE
    elif key == "feed":
        schedule = [(0.01, [0.3, 0.1], None), (0.2, [1.0, -2.0], {"gain": 3.0}), (0.013, [0.0, 1.0], None)]
    else:
        schedule = [(0.1, [2.0], None), (0.031, [0.5], None), (0.2, [3.0], None)]
    s = Slave(b).start(inputs=dict(zip(b.inputs, schedule[0][1])))
    got, _ = run_slave(s, schedule)
    s.close()
    ref = reference(b.spec, start_vector(b.spec.parameters), schedule)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)


def test_two_instances_independent(fmus):
    b = fmus["osc"]
    pa, pb = {"k": 3.0}, {"k": 7.0, "c": 0.9, "n": 1}
    sched_a = OSC_SCHEDULE
    sched_b = [(H, [u[0] * -2.0], p) for H, u, p in OSC_SCHEDULE]
    alone_a, _ = run_slave(Slave(b, "a").start(params=pa), sched_a)
    alone_b, _ = run_slave(Slave(b, "b").start(params=pb), sched_b)
    a, c = Slave(b, "a2").start(params=pa), Slave(b, "b2").start(params=pb)
    ya, yb, ta, tb = [a.y()], [c.y()], 0.0, 0.0
    for (Ha, ua, qa), (Hb, ub, qb) in zip(sched_a, sched_b):
        a.set({"F": ua[0], **(qa or {})})
        c.set({"F": ub[0], **(qb or {})})
        a.fmu.doStep(ta, Ha)
        c.fmu.doStep(tb, Hb)
        ta, tb = ta + Ha, tb + Hb
        ya.append(a.y())
        yb.append(c.y())
    assert np.array_equal(np.array(ya), alone_a)
    assert np.array_equal(np.array(yb), alone_b)
    assert not np.array_equal(alone_a, alone_b)
    a.close()
    c.close()


# ------------------------------------------------------------- FMU state

def test_get_set_fmu_state_bit_for_bit(fmus):
    b = fmus["osc"]
    s = Slave(b).start()
    _, t = run_slave(s, OSC_SCHEDULE[:3])
    state = s.fmu.getFMUstate()
    first, _ = run_slave(s, OSC_SCHEDULE[3:], t0=t)
    s.fmu.setFMUstate(state)
    again, _ = run_slave(s, OSC_SCHEDULE[3:], t0=t)
    assert np.array_equal(first, again)
    s.fmu.freeFMUstate(state)
    s.close()


_CHILD = r"""
import json, sys
from pathlib import Path
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave
unzip, data, sched = sys.argv[1], Path(sys.argv[2]).read_bytes(), json.loads(sys.argv[3])
md = read_model_description(unzip)
vr = {v.name: v.valueReference for v in md.modelVariables}
outs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
f = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName="child")
f.instantiate()
f.setupExperiment(startTime=0.0)
f.enterInitializationMode()
f.exitInitializationMode()
f.setFMUstate(f.deSerializeFMUstate(data))
t = sched["t"]
ys = [f.getReal(outs)]
for H, u, p in sched["steps"]:
    f.setReal([vr["F"]], u)
    for name, value in (p or {}).items():
        (f.setInteger if name == "n" else f.setReal)([vr[name]], [value])
    f.doStep(t, H)
    t += H
    ys.append(f.getReal(outs))
print(json.dumps([[v.hex() for v in y] for y in ys]))
f.terminate()
f.freeInstance()
"""


def test_serialized_state_in_new_process(fmus, tmp_path):
    b = fmus["osc"]
    s = Slave(b).start()
    _, t = run_slave(s, OSC_SCHEDULE[:3])
    state = s.fmu.getFMUstate()
    data = s.fmu.serializeFMUstate(state)
    first, _ = run_slave(s, OSC_SCHEDULE[3:], t0=t)
    s.close()
    blob = tmp_path / "state.bin"
    blob.write_bytes(data)
    r = subprocess.run([sys.executable, "-c", _CHILD, str(b.unzip), str(blob),
                        json.dumps({"t": t, "steps": OSC_SCHEDULE[3:]})],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    child = np.array([[float.fromhex(v) for v in y] for y in json.loads(r.stdout.splitlines()[-1])])
    assert np.array_equal(first, child)


def test_foreign_or_broken_state_refused(fmus):
    osc, feed = Slave(fmus["osc"]).start(), Slave(fmus["feed"]).start()
    data = osc.fmu.serializeFMUstate(osc.fmu.getFMUstate())
    other = feed.fmu.serializeFMUstate(feed.fmu.getFMUstate())
    feed.expect_error(feed.fmu.deSerializeFMUstate, data, reason="GUID")
    osc.expect_error(osc.fmu.deSerializeFMUstate, other, reason="GUID")
    osc.expect_error(osc.fmu.deSerializeFMUstate, data[:-9], reason="truncated")
    osc.expect_error(osc.fmu.deSerializeFMUstate, data[:40], reason="truncated")
    osc.expect_error(osc.fmu.deSerializeFMUstate, b"x" * len(data), reason="bad magic")
    corrupt = bytearray(data)
    corrupt[150] ^= 0x01
    osc.expect_error(osc.fmu.deSerializeFMUstate, bytes(corrupt), reason="checksum")
    version = bytearray(data)
    version[8] = 99
    osc.expect_error(osc.fmu.deSerializeFMUstate, bytes(version), reason="format version")
    # an in-memory state of another FMU is refused by setFMUstate too
    feed_state = feed.fmu.getFMUstate()
    osc.expect_error(osc.fmu.setFMUstate, feed_state, reason="not made by this FMU")
    # the good image still works, and the instances are fine
    osc.fmu.setFMUstate(osc.fmu.deSerializeFMUstate(data))
    osc.fmu.doStep(0.0, 0.01)
    osc.close()
    feed.close()


# ----------------------------------------------------- directional derivative

def _fd(s: Slave, known: str, outs: list[str], eps_rel=1e-6):
    vr_k = s.b.vr[known]
    v0 = s.fmu.getReal([vr_k])[0]
    eps = eps_rel * max(1.0, abs(v0))
    s.fmu.setReal([vr_k], [v0 + eps])
    yp = np.array(s.fmu.getReal([s.b.vr[o] for o in outs]))
    s.fmu.setReal([vr_k], [v0 - eps])
    ym = np.array(s.fmu.getReal([s.b.vr[o] for o in outs]))
    s.fmu.setReal([vr_k], [v0])
    return (yp - ym) / (2 * eps)


def _check_dd(s: Slave, knowns, outs):
    for known in knowns:
        dd = np.array(s.fmu.getDirectionalDerivative([s.b.vr[o] for o in outs], [s.b.vr[known]], [1.0]))
        fd = _fd(s, known, outs)
        np.testing.assert_allclose(dd, fd, rtol=1e-6, atol=1e-8, err_msg=known)


def test_directional_derivatives(fmus):
    for key in ("osc", "feed"):
        b = fmus[key]
        s = Slave(b)
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        # initialization mode: knowns are inputs and parameters (initial exact),
        # through x0 = init(p)
        _check_dd(s, [n for n in b.params if s.type(n) == "Real"] + b.inputs, b.outputs)
        s.fmu.exitInitializationMode()
        run_slave(s, OSC_SCHEDULE[:4] if key == "osc" else [(0.1, [0.3, 0.8], None)])
        _check_dd(s, b.inputs, b.outputs)
        # a combination of knowns is J @ dv
        vu = [b.vr[o] for o in b.outputs]
        vk = [b.vr[i] for i in b.inputs]
        dv = [0.3 * (j + 1) for j in range(len(vk))]
        full = np.array(s.fmu.getDirectionalDerivative(vu, vk, dv))
        cols = [np.array(s.fmu.getDirectionalDerivative(vu, [k], [1.0])) for k in vk]
        np.testing.assert_allclose(full, sum(c * d for c, d in zip(cols, dv)), rtol=1e-14, atol=1e-14)
        # any other value reference is refused
        s.expect_error(s.fmu.getDirectionalDerivative, vu, [b.vr[b.params[0]]], [1.0],
                       reason="is not a Real input")
        s.expect_error(s.fmu.getDirectionalDerivative, [vk[0]], vk[:1], [1.0],
                       reason="is not a Real output")
        s.expect_error(s.fmu.getDirectionalDerivative, vu, [999], [1.0], reason="999")
        s.close()


# ------------------------------------------------------ rebuild from sources

def test_rebuild_from_sources_alone(fmus, tmp_path):
    b = fmus["osc"]
    unzip = tmp_path / "fmu"
    with zipfile.ZipFile(b.fmu) as z:
        z.extractall(unzip)
    so = unzip / "binaries" / "linux64" / "toy_osc.so"
    so.unlink()
    src = tmp_path / "elsewhere" / "sources"
    shutil.copytree(unzip / "sources", src)  # nothing but the FMU's own sources
    compile_sources(src, so)
    rebuilt, _ = run_slave(Slave(b, unzip=unzip).start(), OSC_SCHEDULE)
    original, _ = run_slave(Slave(b).start(), OSC_SCHEDULE)
    np.testing.assert_allclose(rebuilt, original, rtol=0, atol=1e-15)


def test_only_fmi2_symbols_exported(fmus):
    if shutil.which("nm") is None:
        pytest.skip("needs nm")
    so = fmus["osc"].unzip / "binaries" / "linux64" / "toy_osc.so"
    out = subprocess.run(["nm", "-D", "--defined-only", str(so)], capture_output=True, text=True).stdout
    names = [ln.split()[-1] for ln in out.splitlines() if ln.strip()]
    assert names and all(n.startswith("fmi2") for n in names), names
    assert "fmi2DoStep" in names and "fmi2GetDirectionalDerivative" in names


# --------------------------------------------------------------------- misuse

def test_call_out_of_order(fmus):
    b = fmus["osc"]
    s = Slave(b)
    s.fmu.setupExperiment(startTime=0.0)
    s.expect_error(s.fmu.doStep, 0.0, 0.01, reason="not allowed in state instantiated")
    s.expect_error(s.fmu.exitInitializationMode, reason="not allowed in state instantiated")
    s.fmu.enterInitializationMode()
    s.expect_error(s.fmu.doStep, 0.0, 0.01, reason="not allowed in state initializationMode")
    s.expect_error(s.fmu.setupExperiment, None, 0.0, reason="not allowed")
    s.fmu.exitInitializationMode()
    s.expect_error(s.fmu.enterInitializationMode, reason="not allowed in state stepComplete")
    s.expect_error(s.fmu.cancelStep, reason="not allowed")
    s.fmu.doStep(0.0, 0.01)
    s.fmu.terminate()
    s.expect_error(s.fmu.doStep, 0.01, 0.01, reason="not allowed in state terminated")
    s.fmu.reset()  # back to instantiated
    s.start()
    s.fmu.doStep(0.0, 0.01)
    s.close()


def test_bad_arguments(fmus):
    b = fmus["osc"]
    s = Slave(b)
    s.fmu.setupExperiment(startTime=0.0)
    s.fmu.enterInitializationMode()
    s.set({"c": 0.4})  # fixed parameters can be set until initialization ends
    s.fmu.exitInitializationMode()
    vr = b.vr
    s.expect_error(s.fmu.getReal, [999], reason="unknown value reference 999")
    s.expect_error(s.fmu.setReal, [999], [1.0], reason="unknown value reference 999")
    s.expect_error(s.fmu.setReal, [vr["n"]], [1.0], reason="not Real")
    s.expect_error(s.fmu.getInteger, [vr["k"]], reason="not Integer")
    s.expect_error(s.fmu.setReal, [vr["c"]], [0.5], reason="fixed parameter")
    s.expect_error(s.fmu.setBoolean, [vr["on"]], [False], reason="fixed parameter")
    s.expect_error(s.fmu.setReal, [vr["q"]], [0.5], reason="is an output")
    s.expect_error(s.fmu.setReal, [vr["F"]], [float("nan")], reason="not finite")
    s.expect_error(s.fmu.setReal, [vr["k"], vr["F"]], [2.0, float("inf")], reason="not finite")
    assert s.fmu.getReal([vr["k"], vr["F"], vr["c"]]) == [4.0, 0.5, 0.4]  # nothing changed
    s.expect_error(s.fmu.setString, [0], ["a"], reason="no String variables")
    s.expect_error(s.fmu.doStep, 0.0, 0.0, reason="must be positive")
    s.expect_error(s.fmu.doStep, 0.0, -0.01, reason="must be positive")
    s.expect_error(s.fmu.doStep, 0.0, float("nan"), reason="must be positive")
    s.expect_error(s.fmu.doStep, 0.5, 0.01, reason="differs from the FMU time")
    s.set({"h_max": 0.0})
    s.expect_error(s.fmu.doStep, 0.0, 0.01, reason="substep parameter h_max")
    s.set({"h_max": 0.002})
    s.expect_error(s.fmu.setRealInputDerivatives, [vr["F"]], [1], [0.0], reason="not supported")
    s.expect_error(s.fmu.getRealOutputDerivatives, [vr["q"]], [1], reason="not supported")
    s.expect_error(s.fmu.setDebugLogging, True, ["noSuchCategory"], reason="unknown log category")
    # still usable after every refusal
    s.fmu.doStep(0.0, 0.01)
    assert s.fmu.getRealStatus(2) == pytest.approx(0.01)  # fmi2LastSuccessfulTime
    assert s.fmu.getBooleanStatus(3) is False             # fmi2Terminated
    s.messages.clear()
    s.fmu.setDebugLogging(True, ["logCalls"])
    s.fmu.doStep(0.01, 0.01)
    assert any(m == "fmi2DoStep" for _, _, m in s.messages)
    s.close()


def test_stop_time(fmus):
    s = Slave(fmus["feed"])
    s.fmu.setupExperiment(startTime=0.0, stopTime=0.02)
    s.fmu.enterInitializationMode()
    s.fmu.exitInitializationMode()
    s.fmu.doStep(0.0, 0.01)
    s.fmu.doStep(0.01, 0.01)
    s.expect_error(s.fmu.doStep, 0.02, 0.01, reason="past stopTime")
    s.close()


def test_model_failure(fmus):
    b = fmus["log"]
    s = Slave(b).start()
    s.fmu.doStep(0.0, 0.1)
    good = s.y()
    s.set({"u": 0.0})  # a finite input on which the model gives log(0) = -inf
    s.expect_error(s.fmu.doStep, 0.1, 0.1, reason="non-finite state")
    assert s.y() == good  # state left at the last good value
    # error state: only reset/free/getters/FMU state are allowed
    s.expect_error(s.fmu.doStep, 0.1, 0.1, reason="not allowed in state error")
    s.fmu.reset()
    s.start()
    s.fmu.doStep(0.0, 0.1)
    s.close()


def test_instantiate_refusals(fmus):
    b = fmus["osc"]
    f = FMU2Slave(guid=b.md.guid, unzipDirectory=str(b.unzip), modelIdentifier="toy_osc",
                  instanceName="x")
    msgs = _SINKS.setdefault("refused", [])
    cb = byref(CALLBACKS)
    loc = b.unzip.as_uri().encode()
    assert not f.fmi2Instantiate(b"refused", fmi2CoSimulation, b"{wrong}", loc, cb, 0, 1)
    assert "GUID" in msgs[-1][2]
    assert not f.fmi2Instantiate(b"refused", fmi2ModelExchange, b.md.guid.encode(), loc, cb, 0, 1)
    assert "co-simulation only" in msgs[-1][2]
    assert not f.fmi2Instantiate(b"", fmi2CoSimulation, b.md.guid.encode(), loc, cb, 0, 1)
    assert not f.fmi2Instantiate(b"refused", fmi2CoSimulation, b.md.guid.encode(), loc, None, 0, 1)
    c = f.fmi2Instantiate(b"refused", fmi2CoSimulation, b.md.guid.encode(), loc, cb, 0, 1)
    assert c
    f.fmi2FreeInstance(c)


def test_writable_global_check_is_real(tmp_path):
    """The build refuses generated code with mutable global state."""
    from rnsfmu.fmu import binformat
    if shutil.which("objdump") is None:
        pytest.skip("needs objdump")
    src = tmp_path / "g.c"
    src.write_text("int counter;\nstatic double buf[3];\nstatic const double ok[2] = {1, 2};\n"
                   "double use(int i) { buf[i] = ok[i]; counter++; return buf[0]; }\n")
    obj = tmp_path / "g.o"
    subprocess.run(["gcc", "-O2", "-fPIC", "-c", str(src), "-o", str(obj)], check=True)
    bad = binformat.writable_objects(obj)
    assert any("counter" in b for b in bad) and any("buf" in b for b in bad)
    assert not any(b.startswith("ok ") for b in bad)


def test_an_interrupted_build_starts_no_further_compiler(tmp_path, monkeypatch):
    """Ctrl-C or SIGTERM (the CLI's SystemExit) while the compilers run: the queued compiles are cancelled, not
    started one after another as the pool winds down."""
    import time
    from rnsfmu.fmu import builder
    for k in range(6):
        (tmp_path / f"s{k}.c").write_text(f"int f{k}(void) {{ return {k}; }}\n")
    started = []

    def fake_compile(src_dir, c, target, obj, opt_level):
        started.append(c.name)
        time.sleep(0.3)
        return 0.3

    def interrupted_wait(futures, return_when=None):
        while not started:
            time.sleep(0.01)
        raise KeyboardInterrupt

    monkeypatch.setattr(builder, "_compile_object", fake_compile)
    monkeypatch.setattr(builder, "wait", interrupted_wait)
    monkeypatch.setattr(builder, "compile_jobs", lambda: 1)
    with pytest.raises(KeyboardInterrupt):
        builder._compile_many(tmp_path, {"linux64": tmp_path / "out.so"}, "-O0", 2)
    time.sleep(0.5)
    assert len(started) == 1, started
