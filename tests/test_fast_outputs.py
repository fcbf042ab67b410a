"""The FMU wrapper's fast outputs (FmuSpec.output_fast, cosimulation.c rns_ensure_y): a read of only the first
outputs gets them from output_fast, any read that includes another output from output, and every change of the
point (an input, a parameter, doStep, a restored FMU state, reset) makes both stale. Shown on a toy whose
output_fast differs from output away from the start values (which the builder checks), through FMI 2 and FMI 3;
the Panda's controllers (slow) give the same torques either way."""
from __future__ import annotations

import shutil

import casadi as ca
import numpy as np
import pytest

from rnsfmu.fmu import FmuSpec, Variable, build_fmu
from rnsfmu.ssp.instance import FmuInstance

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
MARK = 1000.0          # output_fast's y1 = output's y1 + MARK (u - 1): equal at the start value u = 1


def toy_spec(honest: bool = False) -> FmuSpec:
    x, u, p, t, h = ca.SX.sym("x", 1), ca.SX.sym("u", 1), ca.SX.sym("p", 1), ca.SX.sym("t"), ca.SX.sym("h")
    y1 = p[0] * x[0] + u[0]
    fast = y1 if honest else y1 + MARK * (u[0] - 1)
    return FmuSpec(
        model_identifier="toy_fast" + ("_honest" if honest else ""), description="fast outputs (toy)",
        parameters=[Variable("k", 2.0, "1", "gain", variability="tunable")],
        inputs=[Variable("u", 1.0, "1", "input")],
        outputs=[Variable("y1", None, "1", "k x + u (fast)"), Variable("y2", None, "1", "x squared")],
        n_states=1,
        init=ca.Function("init", [p], [ca.DM(0.5)]),
        step=ca.Function("step", [x, u, p, t, h], [x + h * u]),
        output=ca.Function("output", [x, u, p, t], [ca.vertcat(y1, x[0] ** 2)]),
        output_fast=ca.Function("output_fast", [x, u, p, t], [fast]))


@pytest.fixture(scope="module", params=[2, 3])
def fmu(request, tmp_path_factory):
    return build_fmu(toy_spec(), tmp_path_factory.mktemp(f"fmi{request.param}"), fmi_version=request.param)


class _Slave:
    """fmpy's FMU2Slave or FMU3Slave of ``fmu``, initialised at the start values; get/set by name."""

    def __init__(self, fmu, name="toy"):
        from fmpy import extract, instantiate_fmu, read_model_description
        self.md = read_model_description(str(fmu))
        self.three = self.md.fmiVersion.startswith("3")
        self.f = instantiate_fmu(extract(str(fmu)), self.md, fmi_type="CoSimulation")
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        if not self.three:
            self.f.setupExperiment(startTime=0.0)
        self.f.enterInitializationMode()
        self.f.exitInitializationMode()

    def get(self, names):
        refs = [self.vr[n] for n in names]
        return list(self.f.getFloat64(refs) if self.three else self.f.getReal(refs))

    def set(self, name, value):
        (self.f.setFloat64 if self.three else self.f.setReal)([self.vr[name]], [value])

    def step(self, t, h):
        self.f.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    def close(self):
        self.f.terminate()
        self.f.freeInstance()


def test_a_read_of_the_fast_outputs_alone_uses_output_fast(fmu):
    s = _Slave(fmu)
    try:
        assert s.get(["y1"]) == [2.0 * 0.5 + 1.0]                    # the start point: both functions agree
        s.set("u", 3.0)
        fast = 2.0 * 0.5 + 3.0 + MARK * 2.0
        assert s.get(["y1"]) == [fast]                               # output_fast
        assert s.get(["y1"]) == [fast]                               # kept: nothing changed
        assert s.get(["y2", "y1"]) == [0.25, 4.0]                    # y2 asked for: output, all of y
        assert s.get(["y1"]) == [4.0]                                # y valid: no recomputation
        s.set("k", 3.0)
        assert s.get(["y1"]) == [3.0 * 0.5 + 3.0 + MARK * 2.0]       # a parameter made both stale
        s.step(0.0, 0.1)
        x = 0.5 + 0.1 * 3.0
        assert s.get(["y1"]) == [3.0 * x + 3.0 + MARK * 2.0]          # doStep made both stale
        assert s.get(["y1", "y2"]) == [3.0 * x + 3.0, x ** 2]
        state = s.f.getFMUState()
        s.set("u", 1.0)
        assert s.get(["y1"]) == [3.0 * x + 1.0]
        s.f.setFMUState(state)                                       # restored: u = 3 again, y valid
        assert s.get(["y1"]) == [3.0 * x + 3.0]
        s.set("u", 2.0)
        assert s.get(["y1"]) == [3.0 * x + 2.0 + MARK]
        s.f.setFMUState(state)                                       # the fast value is not the state's
        assert s.get(["y1"]) == [3.0 * x + 3.0]
        s.f.freeFMUState(state)
    finally:
        s.close()


def test_the_builder_refuses_a_fast_function_that_disagrees_at_the_start_values(tmp_path):
    spec = toy_spec()
    x, u, p, t = ca.SX.sym("x", 1), ca.SX.sym("u", 1), ca.SX.sym("p", 1), ca.SX.sym("t")
    spec.output_fast = ca.Function("output_fast", [x, u, p, t], [x[0] ** 2])       # y2's value in y1's place
    with pytest.raises(ValueError, match=r"output_fast differs from output's first 1 entries.*y1"):
        build_fmu(spec, tmp_path)
    spec.output_fast = ca.Function("output_fast", [x, u, p, t], [ca.vertcat(x, x, x)])
    with pytest.raises(ValueError, match="output_fast gives 3 outputs"):
        build_fmu(spec, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["os", "rns"])
def test_the_panda_controllers_give_the_same_torques_fast_or_not(kind):
    from rnsfmu.engines import build_dir
    from rnsfmu.fmu.spatial_models import build_arm
    from rnsfmu.plant import panda
    fmus = build_arm(panda(), build_dir() / "fmus")
    path = fmus[f"rnsfmu_panda_{kind}_controller"] if isinstance(fmus, dict) else None
    a, b = FmuInstance.open(path, name="a"), FmuInstance.open(path, name="b")
    try:
        a.start({}), b.start({})
        md = a.md
        ins = [v for v in md.modelVariables if v.causality == "input"]
        outs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
        tau = [a.vr[f"tau[{k}]"] for k in range(1, 8)]
        rng = np.random.default_rng(1)
        for k in range(30):
            u = [float(v.start or 0.0) + 0.02 * rng.standard_normal() for v in ins]
            for s in (a, b):
                s.fmu.setReal([v.valueReference for v in ins], u)
            assert a.fmu.getReal(tau) == b.fmu.getReal(outs)[:7]
            for s in (a, b):
                s.fmu.doStep(k * 1e-3, 1e-3)
    finally:
        a.close(), b.close()
