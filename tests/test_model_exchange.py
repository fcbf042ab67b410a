"""Model Exchange in the same FMI 2.0 FMUs (issue 14 item 4).

The planar plant under the torques recorded from a co-simulation closed loop: fmpy's ME simulation (CVode,
rtol 1e-10) equals the co-simulation plant (RK4, substep 1e-5) at every communication point to the integrators'
tolerances; ME directional derivatives equal central differences of fmi2GetDerivatives / fmi2GetReal; the
modelDescriptions (ModelExchange element, Derivatives, dependencies) pass fmpy's validation and fmutool's check;
the ME state machine refuses calls out of order with a logged fmi2Error (loggingOn = false); the Panda plant once.
"""
import ctypes
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import calloc, free
from fmpy.fmi2 import (FMU2Model, FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2EventInfo, fmi2Real, fmi2ValueReference)
from fmpy.logging import addLoggerProxy
from fmpy.validation import validate_fmu
from test_fmu_wrapper import _SINKS, _log

IDS = ["rnsfmu_plant", "rnsfmu_rns_controller", "rnsfmu_os_controller", "rnsfmu_trajectory"]
STEP = 1e-3
T_END = 1.0
FMI2_ERROR = 3

# fmpy's logger proxy (it formats the variadic message) keeps ONE process-wide pointer to the last logger given to
# addLoggerProxy, for every callback structure it proxies. The test modules share one router, test_fmu_wrapper's
# _log (messages by instance name into its _SINKS): every Me gets fresh callbacks with it (registering a structure
# twice would make the proxy call itself), and the module leaves the proxy pointed at it (fmpy's simulate_fmu,
# called here, points it at a logger of its own that dies with the call).
_KEEP = []


def _callbacks():
    cb = fmi2CallbackFunctions()
    fn = fmi2CallbackLoggerTYPE(_log)
    cb.logger = fn
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(ctypes.byref(cb))
    _KEEP.append((cb, fn))
    return cb


@pytest.fixture(scope="module", autouse=True)
def _proxy_left_live():
    yield
    _callbacks()


class Me:
    """An instance on the raw fmi2 functions (Model Exchange unless fmu_type=1; loggingOn = false), its log kept."""
    _count = 0

    def __init__(self, path, tmp, name="me", fmu_type=0):
        Me._count += 1
        name = f"{name}{Me._count}"
        self.md = read_model_description(str(path))
        self.dir = extract(str(path), str(tmp / name))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.log = _SINKS.setdefault(name, [])
        self.fmu = FMU2Model(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.modelExchange.modelIdentifier, instanceName=name)
        lib = self.fmu.dll
        self.lib = lib
        self.cb = _callbacks()
        lib.fmi2Instantiate.restype = ctypes.c_void_p
        lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                                        ctypes.POINTER(fmi2CallbackFunctions), ctypes.c_int, ctypes.c_int]
        self.c = lib.fmi2Instantiate(name.encode(), fmu_type, self.md.guid.encode(),
                                     Path(self.dir).as_uri().encode(), ctypes.byref(self.cb), 0, 0)
        assert self.c, self.log
        self.nx = self.md.numberOfContinuousStates

    def call(self, fname, *args):
        f = getattr(self.lib, fname)
        f.restype = ctypes.c_int
        return f(ctypes.c_void_p(self.c), *args)

    def reals(self, values):
        return (fmi2Real * max(len(values), 1))(*values)

    def vrs(self, names):
        return (fmi2ValueReference * max(len(names), 1))(*[self.vr[n] for n in names])

    def get(self, names):
        out = (fmi2Real * len(names))()
        assert self.call("fmi2GetReal", self.vrs(names), ctypes.c_size_t(len(names)), out) == 0, self.log
        return np.array(out[:])

    def set(self, names, values):
        return self.call("fmi2SetReal", self.vrs(names), ctypes.c_size_t(len(names)), self.reals(list(values)))

    def derivatives(self):
        out = (fmi2Real * self.nx)()
        st = self.call("fmi2GetDerivatives", out, ctypes.c_size_t(self.nx))
        assert st == 0, self.log
        return np.array(out[:])

    def set_states(self, x):
        return self.call("fmi2SetContinuousStates", self.reals(list(x)), ctypes.c_size_t(len(x)))

    def states(self):
        out = (fmi2Real * self.nx)()
        assert self.call("fmi2GetContinuousStates", out, ctypes.c_size_t(self.nx)) == 0, self.log
        return np.array(out[:])

    def ddir(self, unknowns, knowns, dv):
        out = (fmi2Real * len(unknowns))()
        st = self.call("fmi2GetDirectionalDerivative", self.vrs(unknowns), ctypes.c_size_t(len(unknowns)),
                       self.vrs(knowns), ctypes.c_size_t(len(knowns)), self.reals(list(dv)), out)
        assert st == 0, self.log
        return np.array(out[:])

    def new_discrete_states(self):
        info = fmi2EventInfo()
        return self.call("fmi2NewDiscreteStates", ctypes.byref(info))

    def to_continuous_time(self, t0=0.0):
        assert self.call("fmi2SetupExperiment", 0, ctypes.c_double(0.0), ctypes.c_double(t0), 0,
                         ctypes.c_double(0.0)) == 0
        assert self.call("fmi2EnterInitializationMode") == 0
        assert self.call("fmi2ExitInitializationMode") == 0, self.log
        assert self.new_discrete_states() == 0, self.log
        assert self.call("fmi2EnterContinuousTimeMode") == 0, self.log

    def errors(self):
        return [m for s, _, m in self.log if s == FMI2_ERROR]

    def free(self):
        self.lib.fmi2FreeInstance.argtypes = [ctypes.c_void_p]
        self.lib.fmi2FreeInstance(ctypes.c_void_p(self.c))


# ------------------------------------------------------------------ the co-simulation run whose torques are replayed

def _slave(path, tmp, name):
    md = read_model_description(str(path))
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path), str(tmp / name)),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    return md, s, {v.name: v.valueReference for v in md.modelVariables}


@pytest.fixture(scope="module")
def recorded(fmus, tmp_path_factory):
    """The RNS-C closed loop in co-simulation (Gauss-Seidel, 1 ms) at the FMUs' defaults: the plant's torque held
    over each step and the plant's outputs at each communication point."""
    tmp = tmp_path_factory.mktemp("cs_loop")
    _, plant, pv = _slave(fmus["rnsfmu_plant"], tmp, "plant")
    _, ctrl, cv = _slave(fmus["rnsfmu_rns_controller"], tmp, "ctrl")
    _, traj, tv = _slave(fmus["rnsfmu_trajectory"], tmp, "traj")
    for s in (plant, ctrl, traj):
        s.exitInitializationMode()
    n = 3
    links = ([(f"theta[{k}]", f"theta[{k}]") for k in range(1, n + 1)]
             + [(f"theta_dot[{k}]", f"theta_dot[{k}]") for k in range(1, n + 1)]
             + [("f_normal", "f_meas"), ("base_force_x", "base_force_x"), ("base_force_z", "base_force_z")])
    refs = ["x_des", "v_des", "a_des", "f_des"]
    taus = [f"tau[{k}]" for k in range(1, n + 1)]
    N = int(round(T_END / STEP))
    tau, f_normal = np.zeros((N, n)), np.zeros(N)
    for k in range(N):
        t = k * STEP
        y = plant.getReal([pv[a] for a, _ in links])
        f_normal[k] = y[2 * n]
        r = traj.getReal([tv[a] for a in refs])
        ctrl.setReal([cv[b] for _, b in links] + [cv[a] for a in refs], list(y) + list(r))
        tau[k] = ctrl.getReal([cv[a] for a in taus])
        plant.setReal([pv[a] for a in taus], list(tau[k]))
        for s in (plant, ctrl, traj):
            s.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
    for s in (plant, ctrl, traj):
        s.terminate()
        s.freeInstance()
    assert f_normal.max() > 1.0, "no contact force: the contact dynamics would not be tested"
    return tau


def _cs_plant(path, tmp, tau, substep, unilateral=False, f_normal=None):
    """The co-simulation plant alone under tau (held per step): theta, theta_dot at every communication point
    (and f_normal appended to the list ``f_normal`` when given)."""
    md, s, v = _slave(path, tmp, f"replay{substep}{unilateral}{len(tau)}{abs(hash(tau.tobytes()))}")
    s.setReal([v["substep"]], [substep])
    s.setBoolean([v["surface.unilateral"]], [unilateral])
    s.exitInitializationMode()
    names = [f"theta[{k}]" for k in (1, 2, 3)] + [f"theta_dot[{k}]" for k in (1, 2, 3)]
    out = [s.getReal([v[n] for n in names])]
    for k, row in enumerate(tau):
        s.setReal([v[f"tau[{j}]"] for j in (1, 2, 3)], list(row))
        s.doStep(currentCommunicationPoint=k * STEP, communicationStepSize=STEP)
        out.append(s.getReal([v[n] for n in names]))
        if f_normal is not None:
            f_normal.append(s.getReal([v["f_normal"]])[0])
    s.terminate()
    s.freeInstance()
    return np.array(out)


def _me_plant(path, tau, rtol, unilateral=False):
    """fmpy's ME simulation (CVode) of the plant under tau held per step: theta, theta_dot on the step grid."""
    N = len(tau)
    # piecewise-constant input table: each step's torque from t_k to t_k+1 (duplicate times = discontinuities,
    # where fmpy stops the integrator: a time event)
    t = np.repeat(np.arange(N + 1) * STEP, 2)[1:-1]
    rows = np.repeat(tau, 2, axis=0)
    dtype = [("time", np.float64)] + [(f"tau[{k}]", np.float64) for k in (1, 2, 3)]
    signals = np.array([tuple([ti] + list(r)) for ti, r in zip(t, rows)], dtype=dtype)
    names = [f"theta[{k}]" for k in (1, 2, 3)] + [f"theta_dot[{k}]" for k in (1, 2, 3)]
    res = simulate_fmu(str(path), fmi_type="ModelExchange", solver="CVode", relative_tolerance=rtol,
                       stop_time=N * STEP, output_interval=STEP, input=signals, output=names,
                       start_values={"surface.unilateral": unilateral})
    grid = np.arange(N + 1) * STEP
    # fmpy records left and right values at an input event; the states are continuous, both agree
    return np.column_stack([np.interp(grid, res["time"], res[n]) for n in names])


def test_me_plant_equals_cs_plant_under_recorded_torques(fmus, recorded, tmp_path, record):
    """fmpy's ME simulation (CVode) of the plant = the CS plant (RK4, substep 1e-5) under the same torques, to
    CVode's tolerance: the difference is ~1e-7 at rtol 1e-10 and falls with rtol (the ME solution converges
    to the CS one)."""
    tau = recorded
    assert np.abs(tau).max() > 1.0, "the recorded torques are trivial: nothing is tested"
    cs = _cs_plant(fmus["rnsfmu_plant"], tmp_path, tau, 1e-5)
    assert np.abs(cs[-1, :3] - cs[0, :3]).max() > 1e-3, "the arm does not move under the recorded torques"
    me = _me_plant(fmus["rnsfmu_plant"], tau, 1e-10)
    err = np.abs(me - cs)
    fine = np.abs(_me_plant(fmus["rnsfmu_plant"], tau, 1e-12) - cs)
    record("ME vs CS plant", {"rtol 1e-10: max |dtheta| rad": err[:, :3].max(),
                              "max |dtheta_dot| rad/s": err[:, 3:].max(),
                              "rtol 1e-12: max |dtheta|": fine[:, :3].max(), "max |dtheta_dot|": fine[:, 3:].max(),
                              "max |theta_dot|": np.abs(cs[:, 3:]).max()})
    assert err[:, :3].max() < 5e-7
    assert err[:, 3:].max() < 4e-6
    assert fine.max() < err.max() / 10
    # the comparison can fail: the CS plant with its default substep (1e-4) is not that close to the ME solution
    coarse = _cs_plant(fmus["rnsfmu_plant"], tmp_path, tau * 1.01, 1e-4)
    assert np.abs(coarse - me).max() > 1e-5


def test_me_unilateral_contact_needs_no_event_indicator(fmus, recorded, tmp_path, record):
    """Unilateral contact, the EE lifted off and back (a -10 N m pulse on joint 3 over 0.3 .. 0.6 s): the kink of
    max(0, K delta + D delta_dot) passes without an event indicator; ME still converges to the CS plant."""
    tau = recorded.copy()
    tau[300:600, 2] -= 10.0
    fn = []
    cs = _cs_plant(fmus["rnsfmu_plant"], tmp_path, tau, 1e-5, unilateral=True, f_normal=fn)
    fn = np.array(fn)
    assert (fn == 0).mean() > 0.3 and fn.max() > 50.0, "no contact loss and impact: nothing is tested"
    err = np.abs(_me_plant(fmus["rnsfmu_plant"], tau, 1e-10, unilateral=True) - cs)
    fine = np.abs(_me_plant(fmus["rnsfmu_plant"], tau, 1e-12, unilateral=True) - cs)
    record("ME vs CS, unilateral contact lost and regained", {
        "time without contact": (fn == 0).mean(), "rtol 1e-10: max |dtheta|": err[:, :3].max(),
        "max |dtheta_dot|": err[:, 3:].max(), "rtol 1e-12: max |dtheta|": fine[:, :3].max(),
        "max |dtheta_dot| ": fine[:, 3:].max()})
    assert err[:, :3].max() < 2e-6 and err[:, 3:].max() < 2e-5
    assert fine.max() < err.max() / 10


def test_me_directional_derivatives_equal_finite_differences(fmus, tmp_path):
    """d der(x)/d(x_c, tau) and d y/d(x_c, tau) from fmi2GetDirectionalDerivative = central differences."""
    m = Me(fmus["rnsfmu_plant"], tmp_path)
    m.to_continuous_time()
    md = m.md
    states = [d.variable.derivative.name for d in md.derivatives]
    ders = [d.variable.name for d in md.derivatives]
    assert states == [f"theta[{k}]" for k in (1, 2, 3)] + [f"theta_dot[{k}]" for k in (1, 2, 3)]
    outs = ["ee_x", "ee_z", "ee_v_x", "f_normal", "kinetic_energy", "penetration", "base_force_x"]
    taus = [f"tau[{k}]" for k in (1, 2, 3)]
    rng = np.random.default_rng(7)
    x0 = m.states() + np.concatenate([0.05 * rng.standard_normal(3), 0.3 * rng.standard_normal(3)])
    u0 = 5.0 * rng.standard_normal(3)
    assert m.set_states(x0) == 0 and m.set(taus, u0) == 0

    def f(x, u):
        assert m.set_states(x) == 0 and m.set(taus, u) == 0
        return np.concatenate([m.derivatives(), m.get(outs), m.get(ders)])

    worst = 0.0
    for j, known in enumerate(states + taus):
        h = 1e-6
        e = np.zeros(9)
        e[j] = h
        fd = (f(x0 + e[:6], u0 + e[6:]) - f(x0 - e[:6], u0 - e[6:])) / (2 * h)
        f(x0, u0)
        ad = m.ddir(ders + outs, [known], [1.0])
        assert np.allclose(fd[:6], fd[6 + len(outs):]), "der() variables differ from fmi2GetDerivatives"
        scale = np.maximum(1.0, np.abs(fd[:6 + len(outs)]))
        worst = max(worst, float((np.abs(ad - fd[:6 + len(outs)]) / scale).max()))
    assert worst < 1e-5, worst
    # the contact's spring/damper term is part of these derivatives (bilateral: a force off the surface too)
    f(x0, u0)
    assert abs(m.get(["f_normal"])[0]) > 10.0
    assert m.errors() == []
    m.free()


def test_me_derivatives_are_the_forward_dynamics(fmus, tmp_path):
    """fmi2GetDerivatives = [theta_dot; qdd] of the plant's CasADi ODE (independent evaluation in Python)."""
    from rnsfmu.plant import PlantSystem, paper_arm
    plant = PlantSystem(paper_arm())
    ode = plant.functions()["ode"]
    m = Me(fmus["rnsfmu_plant"], tmp_path)
    m.to_continuous_time()
    rng = np.random.default_rng(11)
    q = plant.values          # the defaults, as the FMU starts
    for _ in range(5):
        x = m.states() + np.concatenate([0.1 * rng.standard_normal(3), rng.standard_normal(3)])
        u = 10.0 * rng.standard_normal(3)
        assert m.set_states(x) == 0 and m.set([f"tau[{k}]" for k in (1, 2, 3)], u) == 0
        want = np.array(ode(x, u, q)).ravel()
        assert np.allclose(m.derivatives(), want, rtol=1e-12, atol=1e-9)
        assert np.allclose(m.derivatives()[:3], x[3:], rtol=0, atol=0)
    m.free()


@pytest.mark.parametrize("ident", IDS)
def test_model_description_offers_both_interfaces(fmus, ident):
    md = read_model_description(str(fmus[ident]))
    assert md.modelExchange is not None and md.coSimulation is not None
    assert md.modelExchange.modelIdentifier == md.coSimulation.modelIdentifier == ident
    assert md.modelExchange.providesDirectionalDerivative and md.coSimulation.providesDirectionalDerivative
    assert md.numberOfEventIndicators == 0
    assert validate_fmu(str(fmus[ident])) == []
    inputs = {v.name for v in md.modelVariables if v.causality == "input"}
    states = {d.variable.derivative.name for d in md.derivatives}
    for o in md.outputs:   # no output depends on an input directly: the plant has no feedthrough (SSP masters)
        deps = {d.name for d in o.dependencies}
        assert deps <= inputs | states
        if ident == "rnsfmu_plant":
            assert not deps & inputs, o.variable.name
    if ident == "rnsfmu_plant":
        from rnsfmu.ssp.runner import feedthrough as _feedthrough
        assert not _feedthrough(md)     # the SSP runner's (and libcosim alignment's) view: no algebraic loop
        assert md.numberOfContinuousStates == 6
        by = {d.variable.name: {x.name for x in d.dependencies} for d in md.derivatives}
        assert by["der(theta[1])"] == {"theta_dot[1]"}
        assert {"tau[1]", "tau[2]", "tau[3]", "theta[2]"} <= by["der(theta_dot[1])"]
        units = {d.variable.name: d.variable.unit for d in md.derivatives}
        assert units["der(theta[1])"] == "rad/s" and units["der(theta_dot[1])"] == "rad/s2"
        init = {u.variable.name for u in md.initialUnknowns}
        assert {"der(theta_dot[3])", "theta[1]"} <= init
    else:
        assert md.numberOfContinuousStates == 0 and md.derivatives == []


@pytest.mark.parametrize("ident", IDS)
def test_fmutool_check_me(fmus, ident):
    tool = shutil.which("fmutool") or str(Path(sys.executable).with_name("fmutool"))
    res = subprocess.run([tool, "-input", str(fmus[ident]), "-check"], capture_output=True, text=True)
    text = res.stdout + res.stderr
    assert res.returncode == 0 and "No semantic error" in text, text


def test_algebraic_blocks_in_me_equal_cs(fmus, tmp_path):
    """The trajectory as an ME block (0 states): outputs at t from fmi2SetTime = the CS outputs at t."""
    m = Me(fmus["rnsfmu_trajectory"], tmp_path)
    m.to_continuous_time()
    assert m.nx == 0
    md, s, v = _slave(fmus["rnsfmu_trajectory"], tmp_path, "traj_cs")
    s.exitInitializationMode()
    names = ["x_des", "v_des", "a_des", "f_des"]
    moved = 0.0
    for k in range(0, 2001, 100):
        t = k * STEP
        if k:
            s.doStep(currentCommunicationPoint=t - 0.1, communicationStepSize=0.1)
        assert m.call("fmi2SetTime", ctypes.c_double(t)) == 0
        cs = np.array(s.getReal([v[n] for n in names]))
        assert np.array_equal(m.get(names), cs)
        moved = max(moved, abs(cs[0]))
    assert moved > 1e-3
    m.free()


def test_me_state_machine_refuses_out_of_order_calls(fmus, tmp_path):
    """Wrong-state and wrong-interface calls: fmi2Error, a logged reason (loggingOn = false), nothing changed."""
    m = Me(fmus["rnsfmu_plant"], tmp_path)
    buf = (fmi2Real * 6)()

    def refused(fname, *args, match):
        n = len(m.errors())
        assert m.call(fname, *args) == FMI2_ERROR, fname
        new = m.errors()[n:]
        assert new and any(match in e for e in new), (fname, new)

    refused("fmi2GetDerivatives", buf, ctypes.c_size_t(6), match="not allowed in state instantiated")
    refused("fmi2SetTime", ctypes.c_double(0.1), match="not allowed in state instantiated")
    assert m.call("fmi2EnterInitializationMode") == 0
    x_init = m.states()
    refused("fmi2SetContinuousStates", m.reals([0.0] * 6), ctypes.c_size_t(6),
            match="not allowed in state initializationMode")
    assert m.call("fmi2ExitInitializationMode") == 0
    # eventMode
    refused("fmi2SetContinuousStates", m.reals([0.0] * 6), ctypes.c_size_t(6), match="not allowed in state eventMode")
    refused("fmi2CompletedIntegratorStep", 1, ctypes.byref(ctypes.c_int()), ctypes.byref(ctypes.c_int()),
            match="not allowed in state eventMode")
    refused("fmi2DoStep", ctypes.c_double(0.0), ctypes.c_double(1e-3), 1, match="not allowed in state eventMode")
    assert m.new_discrete_states() == 0
    assert m.call("fmi2EnterContinuousTimeMode") == 0
    # continuousTimeMode
    refused("fmi2NewDiscreteStates", ctypes.byref(fmi2EventInfo()), match="not allowed in state continuousTimeMode")
    refused("fmi2EnterContinuousTimeMode", match="not allowed in state continuousTimeMode")
    refused("fmi2GetDerivatives", buf, ctypes.c_size_t(5), match="nx = 5, this FMU has 6")
    refused("fmi2SetContinuousStates", m.reals([0.1, float("nan"), 0, 0, 0, 0]), ctypes.c_size_t(6),
            match="is not finite")
    assert np.array_equal(m.states(), x_init)          # nothing was set
    refused("fmi2SetTime", ctypes.c_double(float("inf")), match="not finite")
    refused("fmi2SetTime", ctypes.c_double(-1.0), match="before the start time")
    refused("fmi2GetEventIndicators", buf, ctypes.c_size_t(1), match="this FMU has 0")
    refused("fmi2SetReal", m.vrs(["surface.stiffness"]), ctypes.c_size_t(1), m.reals([1e4]),
            match="cannot be set in continuousTimeMode")
    refused("fmi2SetReal", m.vrs(["der(theta[1])"]), ctypes.c_size_t(1), m.reals([1.0]),
            match="state derivative and cannot be set")
    assert m.set(["tau[1]"], [1.0]) == 0                 # a continuous input: allowed
    refused("fmi2SetReal", m.vrs(["tau[1]"]), ctypes.c_size_t(1), m.reals([float("nan")]), match="not finite")
    ok = ctypes.c_int(1), ctypes.c_int(1)
    assert m.call("fmi2CompletedIntegratorStep", 1, ctypes.byref(ok[0]), ctypes.byref(ok[1])) == 0
    assert ok[0].value == 0 and ok[1].value == 0
    # an FMU state of this ME instance is refused by a co-simulation instance of the same FMU
    state = ctypes.c_void_p()
    assert m.call("fmi2GetFMUstate", ctypes.byref(state)) == 0
    size = ctypes.c_size_t()
    assert m.call("fmi2SerializedFMUstateSize", state, ctypes.byref(size)) == 0
    image = (ctypes.c_char * size.value)()
    assert m.call("fmi2SerializeFMUstate", state, image, size) == 0
    cs = Me(fmus["rnsfmu_plant"], tmp_path, name="cs", fmu_type=1)
    other = ctypes.c_void_p()
    assert cs.call("fmi2DeSerializeFMUstate", image, size, ctypes.byref(other)) == FMI2_ERROR
    assert any("other interface" in e for e in cs.errors()), cs.errors()
    refused_cs = len(cs.errors())
    assert cs.call("fmi2EnterInitializationMode") == 0
    assert cs.call("fmi2GetDerivatives", buf, ctypes.c_size_t(6)) == FMI2_ERROR
    assert "this instance is co-simulation" in " ".join(cs.errors()[refused_cs:])
    # and restored in its own instance: same states
    assert m.set_states(np.zeros(6)) == 0
    assert m.call("fmi2DeSerializeFMUstate", image, size, ctypes.byref(state)) == 0
    assert m.call("fmi2SetFMUstate", state) == 0
    assert np.array_equal(m.states(), x_init)
    assert m.call("fmi2FreeFMUstate", ctypes.byref(state)) == 0
    assert m.call("fmi2EnterEventMode") == 0 and m.call("fmi2Terminate") == 0
    cs.free()
    m.free()


def test_held_torque_changes_at_events_only(fmus, tmp_path):
    """base_force_* (the torque of the last step) follows tau at fmi2NewDiscreteStates, not in continuous time;
    the derivatives follow tau at once."""
    m = Me(fmus["rnsfmu_plant"], tmp_path)
    m.to_continuous_time()
    taus = [f"tau[{k}]" for k in (1, 2, 3)]
    b0 = m.get(["base_force_x", "base_force_z"])
    d0 = m.derivatives()
    assert m.set(taus, [20.0, -5.0, 3.0]) == 0
    assert np.array_equal(m.get(["base_force_x", "base_force_z"]), b0)
    assert np.abs(m.derivatives() - d0).max() > 1.0
    assert m.call("fmi2EnterEventMode") == 0 and m.new_discrete_states() == 0
    b1 = m.get(["base_force_x", "base_force_z"])
    assert np.abs(b1 - b0).max() > 1.0
    # the same as a co-simulation plant that held this torque over its last step (h -> 0: same state)
    md, s, v = _slave(fmus["rnsfmu_plant"], tmp_path, "cs_held")
    s.exitInitializationMode()
    s.setReal([v[n] for n in taus], [20.0, -5.0, 3.0])
    s.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-9)
    assert np.allclose(s.getReal([v["base_force_x"], v["base_force_z"]]), b1, rtol=1e-6, atol=1e-6)
    m.free()


# ------------------------------------------------------------------ the Panda plant (built once into build/fmus)

@pytest.fixture(scope="module")
def panda_plant():
    """The spatial study's Panda plant FMU (the same spec as engines.fmu_specs of a panda-* scenario)."""
    from rnsfmu.fmu.builder import build_fmu
    from rnsfmu.fmu.spatial_models import identifiers, table_plant_spec
    from rnsfmu.plant.arms import arm_description, resolve_arm
    from rnsfmu.plant.table import TablePlant
    plant = TablePlant(arm_description(resolve_arm("panda")))
    fmu = build_fmu(table_plant_spec(plant, identifiers("panda")["plant"]), Path(__file__).resolve().parents[1]
                    / "build" / "fmus", platforms="linux64")
    return fmu, plant


@pytest.mark.slow
def test_panda_plant_model_exchange(panda_plant, tmp_path, record):
    """Panda: fmi2GetDerivatives = the CasADi ODE; ME directional derivatives = central differences; fmpy's ME
    run (CVode) = the CS run over 0.2 s of the arm falling onto the table under zero torque."""
    fmu, plant = panda_plant
    assert validate_fmu(str(fmu)) == []
    m = Me(fmu, tmp_path, name="panda")
    assert m.nx == 14
    m.to_continuous_time()
    ode = plant.functions()["ode"]
    taus = [f"tau[{k}]" for k in range(1, 8)]
    rng = np.random.default_rng(5)
    x0 = m.states()
    for _ in range(3):
        x = x0 + np.concatenate([0.05 * rng.standard_normal(7), 0.5 * rng.standard_normal(7)])
        u = 5.0 * rng.standard_normal(7)
        assert m.set_states(x) == 0 and m.set(taus, u) == 0
        want = np.array(ode(x, u, plant.values)).ravel()
        assert np.allclose(m.derivatives(), want, rtol=1e-10, atol=1e-8)
    ders = [d.variable.name for d in m.md.derivatives]
    worst = 0.0
    for known, h in (("theta[2]", 1e-6), ("theta_dot[4]", 1e-6), ("tau[6]", 1e-4)):
        xs, us = x.copy(), u.copy()

        def f(sign):
            xx, uu = xs.copy(), us.copy()
            if known.startswith("tau"):
                uu[int(known[4]) - 1] += sign * h
            else:
                i = int(known[-2]) - 1 + (7 if known.startswith("theta_dot") else 0)
                xx[i] += sign * h
            assert m.set_states(xx) == 0 and m.set(taus, uu) == 0
            return m.derivatives()
        fd = (f(1) - f(-1)) / (2 * h)
        assert m.set_states(xs) == 0 and m.set(taus, us) == 0
        ad = m.ddir(ders, [known], [1.0])
        worst = max(worst, float((np.abs(ad - fd) / np.maximum(1.0, np.abs(fd))).max()))
    assert worst < 1e-5, worst
    m.free()
    names = [f"theta[{k}]" for k in range(1, 8)]
    me = simulate_fmu(str(fmu), fmi_type="ModelExchange", solver="CVode", relative_tolerance=1e-10,
                      stop_time=0.2, output_interval=1e-3, output=names + ["f_normal"])
    cs = simulate_fmu(str(fmu), fmi_type="CoSimulation", stop_time=0.2, output_interval=1e-3,
                      output=names + ["f_normal"])
    a = np.column_stack([me[n] for n in names])
    b = np.column_stack([np.interp(me["time"], cs["time"], cs[n]) for n in names])
    moved = np.abs(b[-1] - b[0]).max()
    record("Panda ME vs CS", {"max |dtheta| rad": np.abs(a - b).max(), "moved rad": moved,
                              "max f_normal N": cs["f_normal"].max(), "dd rel err": worst})
    assert moved > 1e-3
    assert np.abs(a - b).max() < 1e-6


@pytest.mark.parametrize("ident", IDS)
def test_checker_style_default_run_both_interfaces(fmus, ident):
    """As the FMU Compliance Checker does: the DefaultExperiment's first 0.2 s in ME (fixed-step explicit Euler,
    fmpy's 'Euler' solver) and in CS, inputs at their start values; the outputs agree (algebraic blocks: exactly;
    the plant, at rest at its start state: to 1e-9)."""
    md = read_model_description(str(fmus[ident]))
    outs = [v.name for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    kw = dict(stop_time=0.2, output_interval=float(md.defaultExperiment.stepSize), output=outs)
    me = simulate_fmu(str(fmus[ident]), fmi_type="ModelExchange", solver="Euler",
                      step_size=float(md.defaultExperiment.stepSize), **kw)
    cs = simulate_fmu(str(fmus[ident]), fmi_type="CoSimulation", **kw)
    n = min(len(me), len(cs))
    assert n >= 200
    for o in outs:
        a = np.interp(cs["time"][:n], me["time"], me[o])
        assert np.allclose(a, cs[o][:n], rtol=0, atol=1e-9 * max(1.0, np.abs(cs[o]).max())), o
    if ident == "rnsfmu_trajectory":
        assert np.abs(cs["x_des"]).max() > 0 or np.abs(cs["f_des"]).max() > 0
