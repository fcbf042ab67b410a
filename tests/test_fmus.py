"""The project's four FMUs: standard-clean, and each equal to the Python functions it came from."""
import shutil
import subprocess
import sys

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

import rnsfmu.plant as P
from rnsfmu.controller import Controller
from rnsfmu.controller.trajectory import build_trajectory, trajectory_parameters

IDS = ["rnsfmu_plant", "rnsfmu_rns_controller", "rnsfmu_os_controller", "rnsfmu_trajectory"]


class Slave:
    """An instantiated FMU with name -> value-reference maps (test helper)."""

    def __init__(self, path, tmp, name="inst"):
        self.md = read_model_description(path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=extract(path, str(tmp)),
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate()

    def names(self, causality):
        return [v.name for v in self.md.modelVariables if v.causality == causality]

    def set(self, names, values):
        reals = [(self.vr[n], float(v)) for n, v in zip(names, values) if self.vars[n].type == "Real"]
        ints = [(self.vr[n], int(round(v))) for n, v in zip(names, values) if self.vars[n].type == "Integer"]
        bools = [(self.vr[n], bool(v)) for n, v in zip(names, values) if self.vars[n].type == "Boolean"]
        for setter, items in ((self.fmu.setReal, reals), (self.fmu.setInteger, ints), (self.fmu.setBoolean, bools)):
            if items:
                setter([a for a, _ in items], [b for _, b in items])

    def get(self, names):
        return np.array(self.fmu.getReal([self.vr[n] for n in names]))

    def init(self, params=None):
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        if params:
            self.set(list(params), list(params.values()))
        self.fmu.exitInitializationMode()

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


@pytest.mark.parametrize("ident", IDS)
def test_validate_fmu(fmus, ident):
    assert validate_fmu(str(fmus[ident])) == []


@pytest.mark.parametrize("ident", IDS)
def test_fmutool_check(fmus, ident):
    tool = shutil.which("fmutool") or str(__import__("pathlib").Path(sys.executable).with_name("fmutool"))
    res = subprocess.run([tool, "-input", str(fmus[ident]), "-check"], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
    text = res.stdout + res.stderr
    assert "seems to be compliant with FMI-2.0" in text and "No semantic error" in text, text


@pytest.mark.parametrize("kind", ["rns", "os"])
def test_controller_fmu_equals_casadi(fmus, tmp_path, kind):
    """tau and every diagnostic of the FMU equal the CasADi law on 100 random inputs (1e-12)."""
    arm = P.ArmModel(P.paper_arm())
    ctrl = Controller(arm, kind, surface=P.PlantSystem(P.paper_arm()).surface_model())   # the FMU's defaults
    f = ctrl.function()
    s = Slave(fmus[f"rnsfmu_{kind}_controller"], tmp_path)
    s.init()
    inputs, outputs = s.names("input"), s.names("output")
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(100):
        th = arm.desc.q0 + rng.uniform(-0.3, 0.3, 3)
        thd = rng.uniform(-1, 1, 3)
        r = rng.uniform(-1, 1, 7)
        u = np.r_[th, thd, 5 + r[0], 0.05 * r[1], 0.2 * r[2], r[3], 8 + r[4], 100 * r[5:7]]
        s.set(inputs, u)
        y = s.get(outputs)
        ref = np.concatenate([np.array(v).ravel() for v in f(u[:3], u[3:6], *u[6:11], u[11:13], ctrl.values,
                                                               arm.layout.values)])
        np.testing.assert_allclose(y, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
        worst = max(worst, np.abs(y - ref).max())
    s.close()


def test_plant_fmu_equals_reference_integrator(fmus, tmp_path):
    """Driven by a recorded torque sequence for 1 s (1 ms steps), the plant FMU equals RK4 at 0.1 ms to 1e-9."""
    plant = P.PlantSystem(P.paper_arm())
    f = plant.functions()
    s = Slave(fmus["rnsfmu_plant"], tmp_path)
    s.init()
    outputs = s.names("output")
    rng = np.random.default_rng(5)
    taus = 20 * np.sin(np.outer(np.arange(1000) * 1e-3, [3.0, 5.0, 7.0])) + rng.normal(0, 1, (1000, 3))
    x = np.r_[plant.desc.q0, 0, 0, 0]
    q = plant.values
    tau_prev = np.zeros(3)
    t = 0.0
    for k in range(1000):
        ref = np.concatenate([np.array(v).ravel() for v in f["outputs"](x, tau_prev, q)])
        np.testing.assert_allclose(s.get(outputs), ref, rtol=1e-9, atol=1e-9)
        s.set([f"tau[{i}]" for i in (1, 2, 3)], taus[k])
        s.fmu.doStep(t, 1e-3)   # fmpy raises FMICallException on fmi2Error
        for _ in range(10):
            x = np.array(f["rk4"](x, taus[k], q, 1e-4)).ravel()
        tau_prev = taus[k]
        t = (k + 1) * 1e-3
    s.close()


def test_plant_fmu_state_restore_is_bit_exact(fmus, tmp_path):
    s = Slave(fmus["rnsfmu_plant"], tmp_path)
    s.init({"theta_dot0[1]": 0.5, "theta_dot0[3]": -0.7})
    outputs = s.names("output")
    tau = ["tau[1]", "tau[2]", "tau[3]"]
    for k in range(100):
        s.set(tau, [np.sin(k * 0.1), 1.0, -2.0])
        s.fmu.doStep(k * 1e-3, 1e-3)
    state = s.fmu.getFMUstate()
    blob = s.fmu.serializeFMUstate(state)

    def rest(start):
        out = []
        for k in range(start, start + 200):
            s.set(tau, [np.cos(k * 0.1), -1.0, 2.0])
            s.fmu.doStep(k * 1e-3, 1e-3)
            out.append(s.get(outputs))
        return np.array(out)

    first = rest(100)
    s.fmu.setFMUstate(state)
    again = rest(100)
    s.fmu.setFMUstate(s.fmu.deSerializeFMUstate(blob))
    third = rest(100)
    assert np.array_equal(first, again) and np.array_equal(first, third)
    s.fmu.freeFMUstate(state)
    s.close()


def test_trajectory_fmu_equals_generator(fmus, tmp_path):
    traj = build_trajectory(3)
    w = np.array([p.value for p in trajectory_parameters(3)])
    s = Slave(fmus["rnsfmu_trajectory"], tmp_path)
    s.init()
    outputs = s.names("output")
    for k in range(6001):
        if k % 7 == 0:
            ref = np.concatenate([np.array(v).ravel() for v in traj(k * 1e-3, w)])
            np.testing.assert_allclose(s.get(outputs), ref, rtol=1e-12, atol=1e-15)
        if k < 6000:
            s.fmu.doStep(k * 1e-3, 1e-3)
    s.close()


def test_controller_directional_derivatives(fmus, tmp_path):
    """d tau / d inputs from fmi2GetDirectionalDerivative equals central differences (1e-6 relative)."""
    s = Slave(fmus["rnsfmu_rns_controller"], tmp_path)
    s.init()
    inputs, outputs = s.names("input"), ["tau[1]", "tau[2]", "tau[3]"]
    u0 = np.r_[P.paper_arm().q0 + [0.1, -0.1, 0.2], 0.2, -0.3, 0.4, 6.0, 0.02, 0.1, 0.3, 8.0, 30.0, -20.0]
    s.set(inputs, u0)
    for j, name in enumerate(inputs):
        d = np.array(s.fmu.getDirectionalDerivative([s.vr[o] for o in outputs], [s.vr[name]], [1.0]))
        h = 1e-4 * max(1.0, abs(u0[j]))
        up, um = u0.copy(), u0.copy()
        up[j] += h
        um[j] -= h
        s.set(inputs, up)
        yp = s.get(outputs)
        s.set(inputs, um)
        ym = s.get(outputs)
        s.set(inputs, u0)
        fd = (yp - ym) / (2 * h)
        scale = max(np.abs(fd).max(), 1.0)
        assert np.abs(d - fd).max() <= 1e-6 * scale, (name, d, fd)
    s.close()
