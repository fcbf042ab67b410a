"""Hardening of the shared FMI 2.0 wrapper (issue 15, items 3 and 4, C side).

Each test pins one defect of the wrapper before the hardening:

* min/max of the variable table enforced (setters, end of initialization, restored
  states), Integer values integral, Boolean 0/1;
* the work of one doStep bounded (more than 1e6 substeps: fmi2Discard, stepFailed,
  state left at t0);
* serialized / in-memory FMU states validated field by field;
* an instance tag per FMU (another FMU's instance handle is refused), FMU states
  owned by their instance and freed at fmi2FreeInstance.

The FMUs are small toy specs built here into tmp_path (``hard_osc``: the oscillator
of test_fmu_wrapper.py with min/max on every parameter and the input; ``toy_feed``
from there), driven through fmpy and, where the point is the raw C status or our own
memory callbacks, through ctypes.
"""
from __future__ import annotations

import ctypes
import json
import math
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import casadi as ca
import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy import extract  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE,  # noqa: E402
                       fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions)

from rnsfmu.fmu import FmuSpec, Variable, build_fmu  # noqa: E402
from rnsfmu.fmu.codegen import SpecError  # noqa: E402
from test_fmu_wrapper import ERROR, Built, Slave, feed_spec, live_logger_proxy  # noqa: E402

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

DISCARD = 2
LAST_SUCCESSFUL_TIME = 2   # fmi2StatusKind fmi2LastSuccessfulTime
MAX_SUBSTEPS = 1_000_000   # RNS_MAX_SUBSTEPS of cosimulation.c


@pytest.fixture(autouse=True)
def _live_proxy():
    live_logger_proxy()         # the log of Slave's instances reaches _SINKS whatever ran before

# Offsets of the serialized image (the layout comment of cosimulation.c).
OFF_TIME, OFF_START, OFF_STOP, OFF_LAST = 96, 104, 112, 120
OFF_STATE, OFF_STOP_DEFINED, OFF_X_VALID, OFF_Y_VALID = 128, 132, 136, 140
OFF_VALUES = 144           # x, u, p, y (f64 each), then the FNV-1a 64 checksum


def bounded_spec() -> FmuSpec:
    """The toy oscillator with physical ranges on its parameters and input."""
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 5)
    t, h = ca.SX.sym("t"), ca.SX.sym("h")
    k, c, n, on = p[0], p[1], p[3], p[4]

    def f(x):
        return ca.vertcat(x[1], -k * x[0] - c * x[1] + on * u[0] + 0.1 * n * ca.sin(3 * t))

    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    return FmuSpec(
        model_identifier="hard_osc", description="Damped oscillator with ranges (toy)",
        parameters=[
            Variable("k", 4.0, "N/m", "stiffness", variability="tunable", min=1e-6),
            Variable("c", 0.3, "N.s/m", "damping", variability="fixed", min=0.0),
            Variable("h_max", 0.002, "s", "largest substep", variability="tunable", min=1e-7),
            Variable("n", 2, "", "forcing level", type="Integer", variability="tunable", min=0, max=2),
            Variable("on", True, "", "input switch", type="Boolean", variability="fixed"),
        ],
        inputs=[Variable("F", 0.5, "N", "force", min=-100.0, max=100.0)],
        outputs=[Variable("q", None, "m", "position"),
                 Variable("v", None, "m/s", "velocity")],
        n_states=2,
        init=ca.Function("init", [p], [ca.vertcat(1.0 / k, 0.0)]),
        step=ca.Function("step", [x, u, p, t, h], [x + h * k2]),
        output=ca.Function("output", [x, u, p, t], [ca.vertcat(x[0], x[1])]),
        substep_parameter="h_max")


NX, NU, NP = 2, 1, 5
P_INDEX = {"k": 0, "c": 1, "h_max": 2, "n": 3, "on": 4}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("hard_fmus")
    res = {}
    for key, make in (("osc", bounded_spec), ("feed", feed_spec)):
        spec = make()
        fmu = build_fmu(spec, out)
        res[key] = Built(spec, fmu, Path(extract(str(fmu), str(out / f"{key}_unzipped"))))
    return res


def log_text(s: Slave) -> str:
    return " | ".join(m for _, _, m in s.messages)


def fnv1a64(data: bytes) -> int:
    """The checksum of a serialized state (cosimulation.c: FNV-1a 64 of all bytes before it)."""
    h = 14695981039346656037
    for b in data:
        h = ((h ^ b) * 1099511628211) & 0xFFFFFFFFFFFFFFFF
    return h


def patch(image: bytes, offset: int, fmt: str, value) -> bytes:
    """image with one little-endian field replaced and the checksum recomputed."""
    b = bytearray(image)
    struct.pack_into("<" + fmt, b, offset, value)
    struct.pack_into("<Q", b, len(b) - 8, fnv1a64(bytes(b[:-8])))
    return bytes(b)


def p_offset(name: str) -> int:
    return OFF_VALUES + 8 * (NX + NU + P_INDEX[name])


# ------------------------------------------------------------------ min / max

def test_range_in_model_description_and_validate(built):
    from fmpy.validation import validate_fmu
    by = {v.name: v for v in built["osc"].md.modelVariables}
    assert (by["k"].min, by["n"].min, by["n"].max, by["F"].max) == ("1e-06", "0", "2", "100.0")
    assert validate_fmu(str(built["osc"].fmu)) == []


def test_out_of_range_set_refused(built):
    b = built["osc"]
    s = Slave(b).start()
    vr = b.vr
    # below min: refused, with variable, value and range in the message, nothing changed
    s.expect_error(s.fmu.setReal, [vr["k"]], [-1.0], reason="parameter k = -1 is outside its range")
    assert "1e-06" in log_text(s) and "inf" in log_text(s)
    s.expect_error(s.fmu.setReal, [vr["F"]], [100.5], reason="input F = 100.5 is outside")
    assert "[-100, 100]" in log_text(s)
    # check-all-then-apply: a good element before the bad one is not applied either
    s.expect_error(s.fmu.setReal, [vr["k"], vr["F"]], [7.0, -1e9], reason="input F")
    s.expect_error(s.fmu.setInteger, [vr["n"]], [3], reason="parameter n = 3 is outside its range")
    s.expect_error(s.fmu.setInteger, [vr["n"]], [-1], reason="[0, 2]")
    assert s.fmu.getReal([vr["k"], vr["F"]]) == [4.0, 0.5]
    assert s.fmu.getInteger([vr["n"]]) == [2]
    # the bounds are inclusive
    s.set({"k": 1e-6, "F": -100.0, "n": 0})
    assert s.fmu.getReal([vr["k"], vr["F"]]) == [1e-6, -100.0]
    assert s.fmu.getInteger([vr["n"]]) == [0]
    s.fmu.doStep(0.0, 0.01)
    s.close()


def test_range_checked_before_initialization_too(built):
    b = built["osc"]
    s = Slave(b)
    s.fmu.setupExperiment(startTime=0.0)
    s.expect_error(s.fmu.setReal, [b.vr["c"]], [-0.1], reason="parameter c = -0.1 is outside")
    s.fmu.enterInitializationMode()
    s.expect_error(s.fmu.setReal, [b.vr["c"]], [-0.1], reason="parameter c = -0.1 is outside")
    s.fmu.exitInitializationMode()
    assert s.fmu.getReal([b.vr["c"]]) == [0.3]
    s.close()


def test_substep_below_min_refused(built):
    b = built["osc"]
    s = Slave(b).start()
    s.expect_error(s.fmu.setReal, [b.vr["h_max"]], [1e-10],
                   reason="parameter h_max = 1e-10 is outside its range")
    assert "1e-07" in log_text(s)
    assert s.fmu.getReal([b.vr["h_max"]]) == [0.002]
    s.fmu.doStep(0.0, 0.001)  # and steps still use the old substep
    s.close()


def test_exit_initialization_refuses_out_of_range_parameter(built):
    """Defensive check of the whole p at fmi2ExitInitializationMode.

    The setters refuse every bad value, so the parameter is overwritten in the
    instance's memory (located by its unique bit pattern) to reach the check."""
    b = built["osc"]
    s = Slave(b)
    s.fmu.setupExperiment(startTime=0.0)
    s.fmu.enterInitializationMode()
    marker = 3.0517578125e-05 + 1.2345678901234567  # an unlikely value of k
    s.set({"k": marker})
    addr = s.fmu.component
    raw = ctypes.string_at(addr, 512)
    pattern = struct.pack("<d", marker)
    assert raw.count(pattern) == 1
    off = raw.index(pattern)
    ctypes.memmove(addr + off, struct.pack("<d", -5.0), 8)
    assert s.fmu.getReal([b.vr["k"]]) == [-5.0]
    s.expect_error(s.fmu.exitInitializationMode, reason="parameter k = -5 is outside its range")
    assert "not initialised" in log_text(s)
    # a usage error: still in initialization mode, the value can be set right
    s.set({"k": 4.0})
    s.fmu.exitInitializationMode()
    s.fmu.doStep(0.0, 0.01)
    s.close()


def test_spec_with_start_outside_range_is_refused(tmp_path):
    spec = bounded_spec()
    spec.parameters[0] = Variable("k", 4.0, "N/m", "stiffness", variability="tunable", min=5.0)
    with pytest.raises(SpecError, match=r"k: start 4.0 is outside \[min, max\]"):
        build_fmu(spec, tmp_path)
    spec = bounded_spec()
    spec.parameters[3] = Variable("n", 2, "", "level", type="Integer", variability="tunable",
                                 min=2, max=1)
    with pytest.raises(SpecError, match="min 2.0 > max 1.0"):
        build_fmu(spec, tmp_path)
    spec = bounded_spec()
    spec.parameters[3] = Variable("n", 2, "", "level", type="Integer", variability="tunable",
                                 min=0.5)
    with pytest.raises(SpecError, match="Integer min 0.5 is not an integer"):
        build_fmu(spec, tmp_path)


# ------------------------------------------------------- bounded doStep work

def test_huge_step_is_discarded_before_computing(built):
    b = built["osc"]
    s = Slave(b).start()
    vr = b.vr
    s.fmu.doStep(0.0, 0.01)
    t0 = 0.01
    y0 = s.y()
    saved = s.fmu.getFMUstate()
    before = s.fmu.serializeFMUstate(saved)
    s.messages.clear()
    with pytest.raises(FMICallException) as e:
        s.fmu.doStep(t0, 1e4)  # 5e6 substeps of h_max = 0.002
    assert e.value.status == DISCARD
    text = log_text(s)
    assert "needs 5000000 substeps of h_max = 0.002, more than 1e6 per doStep" in text, text
    assert "take smaller communication steps" in text
    # stepFailed: getters, status, FMU state; the state is still the one at t0
    assert s.fmu.getRealStatus(LAST_SUCCESSFUL_TIME) == t0
    assert s.y() == y0
    after = s.fmu.serializeFMUstate(s.fmu.getFMUstate())
    n_values = 8 * (NX + NU + NP)
    assert after[OFF_TIME:OFF_TIME + 8] == before[OFF_TIME:OFF_TIME + 8]
    assert after[OFF_VALUES:OFF_VALUES + n_values] == before[OFF_VALUES:OFF_VALUES + n_values]
    assert struct.unpack_from("<I", after, OFF_STATE)[0] == 1 << 3  # ST_STEP_FAILED
    s.expect_error(s.fmu.doStep, t0, 0.01, reason="not allowed in state stepFailed")
    s.expect_error(s.fmu.setReal, [vr["F"]], [1.0], reason="not allowed in state stepFailed")
    # the master goes back to the saved state and takes smaller steps
    s.fmu.setFMUstate(saved)
    s.fmu.doStep(t0, 0.01)
    s.fmu.freeFMUstate(saved)
    s.close()


def test_step_of_exactly_the_cap_is_taken(built):
    b = built["osc"]
    h = 0.125  # exact in binary; RK2 of the damped oscillator is stable with it
    s = Slave(b).start(params={"h_max": h})
    s.fmu.doStep(0.0, h * MAX_SUBSTEPS)            # exactly 1e6 substeps: allowed
    with pytest.raises(FMICallException) as e:
        s.fmu.doStep(h * MAX_SUBSTEPS, h * (MAX_SUBSTEPS + 1))  # 1e6 + 1
    assert e.value.status == DISCARD
    assert s.fmu.getRealStatus(LAST_SUCCESSFUL_TIME) == h * MAX_SUBSTEPS
    s.fmu.terminate()      # allowed in stepFailed
    s.fmu.reset()          # and back to instantiated
    s.start()
    s.fmu.doStep(0.0, 0.01)
    s.close()


# ------------------------------------------------------ FMU state validation

@pytest.fixture
def image(built):
    """(slave, serialized state) at t = 0.02 of an experiment with stopTime = 10."""
    b = built["osc"]
    s = Slave(b)
    s.fmu.setupExperiment(startTime=0.0, stopTime=10.0)
    s.fmu.enterInitializationMode()
    s.fmu.exitInitializationMode()
    s.fmu.doStep(0.0, 0.02)
    data = s.fmu.serializeFMUstate(s.fmu.getFMUstate())
    yield s, data
    s.close()


BAD_FIELDS = [
    ("time NaN", OFF_TIME, "d", math.nan, "non-finite time"),
    ("time inf", OFF_TIME, "d", math.inf, "non-finite time"),
    ("start_time NaN", OFF_START, "d", math.nan, "non-finite time"),
    ("stop_time -1e300", OFF_STOP, "d", -1e300, "stop_time -1e+300 before start_time"),
    ("last_successful_time NaN", OFF_LAST, "d", math.nan, "non-finite time"),
    ("start_time after time", OFF_START, "d", 0.5, "before start_time"),
    ("state 3", OFF_STATE, "I", 3, "invalid state-machine state"),
    ("state 1<<9", OFF_STATE, "I", 1 << 9, "invalid state-machine state"),
    ("stop_time_defined 2", OFF_STOP_DEFINED, "I", 2, "is not 0/1"),
    ("x_valid 7", OFF_X_VALID, "I", 7, "is not 0/1"),
    ("y_valid 0xffffffff", OFF_Y_VALID, "I", 0xFFFFFFFF, "is not 0/1"),
    ("x NaN", OFF_VALUES, "d", math.nan, "non-finite value in x, u, p or y"),
    ("u inf", OFF_VALUES + 8 * NX, "d", -math.inf, "non-finite value"),
    ("y NaN", OFF_VALUES + 8 * (NX + NU + NP), "d", math.nan, "non-finite value"),
    ("u out of range", OFF_VALUES + 8 * NX, "d", 1e3, "input F = 1000 is outside its range"),
    ("k out of range", p_offset("k"), "d", -1.0, "parameter k = -1 is outside its range"),
    ("substep below min", p_offset("h_max"), "d", 1e-10, "parameter h_max = 1e-10 is outside"),
    ("Integer not integral", p_offset("n"), "d", 1.5, "parameter n = 1.5 is not an integer"),
    ("Integer out of range", p_offset("n"), "d", 3.0, "parameter n = 3 is outside"),
    ("Boolean 0.5", p_offset("on"), "d", 0.5, "parameter on = 0.5 is not a Boolean"),
]


def test_recomputed_checksum_alone_is_accepted(image):
    s, data = image
    assert patch(data, OFF_TIME, "d", 0.02) == data  # the test's FNV-1a 64 is the wrapper's
    st = s.fmu.deSerializeFMUstate(patch(data, OFF_TIME, "d", 0.015))
    s.fmu.setFMUstate(st)
    s.fmu.doStep(0.015, 0.01)


@pytest.mark.parametrize("what, offset, fmt, value, reason", BAD_FIELDS,
                         ids=[f[0] for f in BAD_FIELDS])
def test_bad_serialized_field_refused(image, what, offset, fmt, value, reason):
    s, data = image
    s.expect_error(s.fmu.deSerializeFMUstate, patch(data, offset, fmt, value), reason=reason)
    # nothing changed: an existing state given to be overwritten is left as it was
    existing = s.fmu.getFMUstate()
    s.expect_error(s.fmu.deSerializeFMUstate, patch(data, offset, fmt, value), existing,
                   reason=reason)
    assert s.fmu.serializeFMUstate(existing) == data
    s.fmu.setFMUstate(existing)
    s.fmu.doStep(0.02, 0.01)
    s.fmu.freeFMUstate(existing)


def test_set_fmu_state_validates_too(image):
    """fmi2SetFMUstate checks the in-memory copy as well (here corrupted in place)."""
    s, _ = image
    state = s.fmu.getFMUstate()
    addr = state.value
    raw = ctypes.string_at(addr, 256)
    pattern = struct.pack("<d", 0.02)  # the time of the state (first double equal to it)
    off = raw.index(pattern)
    ctypes.memmove(addr + off, struct.pack("<d", math.nan), 8)
    s.expect_error(s.fmu.setFMUstate, state, reason="non-finite time")
    assert s.fmu.getRealStatus(LAST_SUCCESSFUL_TIME) == 0.02  # nothing changed
    s.fmu.doStep(0.02, 0.01)
    s.fmu.freeFMUstate(state)


# -------------------------------------------------- instance tag, ownership

_CROSS = r"""
import ctypes, json, sys
from ctypes import byref, c_double, c_uint, c_size_t
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2FMUstate

def slave(unzip, name):
    md = read_model_description(unzip)
    f = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    f.instantiate()
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    f.exitInitializationMode()
    return f

a, b = slave(sys.argv[1], "osc"), slave(sys.argv[2], "feed")
out = {}
for lib, other, tag in ((b, a, "feed_lib_osc_handle"), (a, b, "osc_lib_feed_handle")):
    fn, c = lib._functions, ctypes.c_void_p(other.component)
    vr = (c_uint * 3)(0, 1, 2)
    val = (c_double * 3)(1.0, 2.0, 3.0)
    state = fmi2FMUstate()
    size = c_size_t()
    st = {
        "GetReal": fn["fmi2GetReal"](c, vr, 3, val),
        "SetReal": fn["fmi2SetReal"](c, vr, 1, val),
        "DoStep": fn["fmi2DoStep"](c, 0.0, 0.01, 1),
        "GetFMUstate": fn["fmi2GetFMUstate"](c, byref(state)),
        "SetupExperiment": fn["fmi2SetupExperiment"](c, 0, 0.0, 0.0, 0, 0.0),
        "Terminate": fn["fmi2Terminate"](c),
        "Reset": fn["fmi2Reset"](c),
        "SerializedFMUstateSize": fn["fmi2SerializedFMUstateSize"](c, state, byref(size)),
    }
    fn["fmi2FreeInstance"](c)  # void: must neither crash nor free the foreign instance
    out[tag] = st
# both instances are intact and still work with their own libraries
for f in (a, b):
    f.doStep(0.0, 0.01)
    f.getReal([0])
    f.terminate()
out["ok"] = True
print(json.dumps(out))
"""


def test_other_fmu_instance_handle_refused(built):
    """Both FMUs' libraries in one process (a child, so that a crash fails the test)."""
    r = subprocess.run([sys.executable, "-c", _CROSS, str(built["osc"].unzip),
                        str(built["feed"].unzip)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, f"child failed ({r.returncode}): {r.stderr[-2000:]}"
    out = json.loads(r.stdout.splitlines()[-1])
    assert out.pop("ok") is True
    for tag, statuses in out.items():
        assert statuses == {k: ERROR for k in statuses}, (tag, statuses)


def test_state_of_another_instance_refused(built):
    b = built["osc"]
    s1, s2 = Slave(b, "one").start(), Slave(b, "two").start()
    s1.fmu.doStep(0.0, 0.01)
    st1 = s1.fmu.getFMUstate()
    for fn, args in ((s2.fmu.setFMUstate, (st1,)), (s2.fmu.freeFMUstate, (st1,)),
                     (s2.fmu.serializeFMUstate, (st1,))):
        s2.expect_error(fn, *args, reason="made by another instance")
    # the serialized image is the way to move a state between instances
    s2.fmu.setFMUstate(s2.fmu.deSerializeFMUstate(s1.fmu.serializeFMUstate(st1)))
    s2.fmu.doStep(0.01, 0.01)
    s1.fmu.freeFMUstate(st1)
    s1.close()
    s2.close()


class CountingMemory:
    """allocateMemory/freeMemory callbacks over libc calloc/free that count the calls."""

    def __init__(self):
        libc = ctypes.CDLL(None)
        self._calloc, self._free = libc.calloc, libc.free
        self._calloc.restype, self._calloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t, ctypes.c_size_t]
        self._free.restype, self._free.argtypes = None, [ctypes.c_void_p]
        self.allocated, self.freed, self.live = 0, 0, set()
        self.callbacks = fmi2CallbackFunctions()
        # no logger (NULL): the wrapper logs nothing then
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(self._alloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(self._release)

    def _alloc(self, n, size):
        ptr = self._calloc(n, size)
        if ptr:
            self.allocated += 1
            self.live.add(ptr)
        return ptr

    def _release(self, ptr):
        if ptr:
            assert ptr in self.live, "freeMemory of a pointer not allocated by allocateMemory"
            self.live.discard(ptr)
            self.freed += 1
            self._free(ptr)


def test_open_states_freed_at_free_instance(built):
    b = built["osc"]
    mem = CountingMemory()
    f = FMU2Slave(guid=b.md.guid, unzipDirectory=str(b.unzip), modelIdentifier="hard_osc",
                  instanceName="counted")
    f.instantiate(callbacks=mem.callbacks)
    f.setupExperiment(startTime=0.0)
    f.enterInitializationMode()
    f.exitInitializationMode()
    states = [f.getFMUstate() for _ in range(3)]
    f.doStep(0.0, 0.01)
    restored = f.deSerializeFMUstate(f.serializeFMUstate(states[0]))
    f.getFMUstate()           # an extra one, never referenced again
    f.freeFMUstate(states[1])  # one freed by the importer: unlinked, not freed twice
    f.setFMUstate(restored)
    f.fmi2GetFMUstate(f.component, ctypes.byref(restored))  # overwrites: allocates nothing
    assert mem.allocated == 1 + 5 and mem.freed == 1
    f.terminate()
    f.freeInstance()
    assert mem.freed == mem.allocated == 6 and not mem.live


# ------------------------------------------------------------- time overflow (issue 23)

def test_step_to_a_non_finite_time_refused(built):
    """Two doSteps of 1e308 s took the FMU's time to +inf, after which it refused its own saved state: a step
    whose end t0 + H is not finite (or not after t0: H below the resolution of t0) is refused with fmi2Error
    and a logged reason, the state unchanged, and the instance steps and restores its state as before."""
    b = built["feed"]           # no substep parameter: a 1e308 s step is one evaluation
    s = Slave(b).start()
    s.fmu.doStep(0.0, 1e308)
    assert s.fmu.getRealStatus(LAST_SUCCESSFUL_TIME) == 1e308
    y0 = s.y()                  # (first: reading the outputs marks them computed in the state)
    saved = s.fmu.getFMUstate()
    before = s.fmu.serializeFMUstate(saved)
    s.expect_error(s.fmu.doStep, 1e308, 1e308, reason="is not a finite time after")
    s.expect_error(s.fmu.doStep, 1e308, 1.0, reason="is not a finite time after")   # 1e308 + 1 == 1e308
    assert s.fmu.serializeFMUstate(s.fmu.getFMUstate()) == before
    assert s.y() == y0
    s.fmu.setFMUstate(saved)                     # its own state is still accepted
    s.fmu.doStep(1e308, 1e307)
    assert s.fmu.getRealStatus(LAST_SUCCESSFUL_TIME) == 1e308 + 1e307
    s.fmu.freeFMUstate(saved)
    s.close()
    o = built["osc"]            # with substeps: 0.01 + 1e-19 == 0.01, refused before any substep
    s = Slave(o).start()
    s.fmu.doStep(0.0, 0.01)
    s.expect_error(s.fmu.doStep, 0.01, 1e-19, reason="is not a finite time after 0.01")
    s.fmu.doStep(0.01, 0.01)
    s.close()
