"""The Panda's laws and plant compute what they computed before issue 21's speed work (items 1-2): every FMU's own
CasADi functions (init, output, step; the derivative and the update of Model Exchange; the controllers' directional
derivatives) and the bare laws and the plant step of ``rnsfmu bench`` give the values recorded in
tests/data/panda_before_issue21.json within 1e-12 of each output's scale, on every branch of the laws (fb_mode 0/1/2,
the dynamically consistent inverse on and off, the damped inverses on and off, the deploy options) and of the plant
(friction, joint stops, saturation, payload, the FCI compensation, in and out of contact). Fast: nothing is compiled;
tests/test_build_identity.py checks the FMUs built from these functions through whole runs of panda-rns and panda-os
(slow).

The reference was written by the code before the speed work: ``python tests/test_panda_outputs.py --write``. A
deliberate change of a law or the plant changes these values: write the reference again with the code before that
change and say so in the commit."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

REF = Path(__file__).resolve().parent / "data" / "panda_before_issue21.json"
RTOL = 1e-12

# controller parameter sets: every branch of the laws (the damped inverses act everywhere with threshold 1)
BRANCHES = [dict(fb_mode=m, dyn_consistent=d, **{"damping.threshold": th})
            for m in (0, 1, 2) for d in (0, 1) for th in (1e-7, 1.0)]
DEPLOY = dict(kp_posture=20.0, ki=5.0, ki_rot=5.0, ki_f=1.0, saturate=1.0, gravity_joint_space=0.0, **{"tau_max[2]": 1.0})
CONTROLLER_SETS = ([dict(k_null=1.0, k_rl=1.0, **b) for b in BRANCHES]
                   + [dict(DEPLOY, k_null=2.0, fb_mode=1), dict(DEPLOY, tilde_without_base=1, fci_gravity=1)])
LAW_SETS = [dict(k_null=1.0, k_rl=1.0, **b) for b in BRANCHES] + [dict(tilde_without_base=1, k_null=0.5, fb_mode=1)]
PLANT_SETS = [{}, {"surface.point_z": 0.001}, {"surface.point_z": 0.001, "surface.unilateral": 1, "friction.on": 1,
                                                "friction.viscous": 0.5, "torque_saturation.on": 1,
                                                "payload.mass": 0.5, "payload.com_z": 0.03, "payload.ixx": 1e-3,
                                                "fci_gravity": 1, "fci_gravity.payload": 0.4, "theta0[4]": -3.1, "theta0[7]": 2.95, "joint_stop.on": 1}]


def _specs():
    from rnsfmu.fmu.spatial_models import arm_specs
    from rnsfmu.plant.arms import arm_description
    return {s.model_identifier: s for s in arm_specs(arm_description("panda"))}


def _vector(variables, overrides):
    names = [v.name for v in variables]
    out = np.array([float(v.start) for v in variables])
    for k, v in overrides.items():
        out[names.index(k)] = v
    return out


def _cases():
    """{case name: (function, [inputs])}: the FMUs' functions on every parameter set, the bench's laws and step."""
    from rnsfmu.fmu import codegen
    specs = _specs()
    rng = np.random.default_rng(21)
    cases = {}
    plant = specs["rnsfmu_panda_plant"]
    n = 7
    q0 = _vector(plant.parameters, {})
    tcp = [q0[[v.name for v in plant.parameters].index(f"surface.point_{a}")] for a in "xyz"]
    for i, over in enumerate(PLANT_SETS):
        p = _vector(plant.parameters, over)
        fns = codegen.entry_functions(plant)
        x = np.array(fns["init"](p)).ravel()
        x[:2 * n] += 0.05 * rng.normal(size=2 * n)
        u = 5.0 * rng.normal(size=n)
        cases[f"plant{i}.init"] = (fns["init"], [p])
        for key, extra in (("output", [0.0]), ("step", [0.0, 1e-3]), ("deriv", [0.0]), ("update", [0.0])):
            cases[f"plant{i}.{key}"] = (fns[key], [x, u, p, *extra])
    for kind in ("rns", "os"):
        spec = specs[f"rnsfmu_panda_{kind}_controller"]
        fns = codegen.entry_functions(spec)
        names = [v.name for v in spec.inputs]
        for i, over in enumerate(CONTROLLER_SETS):
            p = _vector(spec.parameters, over)
            u = _vector(spec.inputs, {})
            u[:2 * n] += np.r_[0.05 * rng.normal(size=n), 0.2 * rng.normal(size=n)]
            for k, a in enumerate("xyz"):
                u[names.index(f"p_des_{a}")] = tcp[k] + 0.01 * rng.normal()
                u[names.index(f"v_des_{a}")] = 0.05 * rng.normal()
                u[names.index(f"a_des_{a}")] = 0.1 * rng.normal()
                u[names.index(f"base_moment_{a}")] = 5.0 * rng.normal()
            u[names.index("base_force_z")] = 9.81 * 1e4 + 50.0 * rng.normal()
            u[names.index("f_des")], u[names.index("f_meas")] = 10.0, 10.0 + rng.normal()
            x = 1e-3 * rng.normal(size=spec.n_states)
            cases[f"{kind}{i}.output"] = (fns["output"], [x, u, p, 0.0])
            cases[f"{kind}{i}.step"] = (fns["step"], [x, u, p, 0.0, 1e-3])
            if "deriv" in fns:
                cases[f"{kind}{i}.deriv"] = (fns["deriv"], [x, u, p, 0.0])
            du, dp = rng.normal(size=len(u)), 1e-3 * rng.normal(size=len(p))   # fmi2GetDirectionalDerivative
            cases[f"{kind}{i}.dder"] = (fns["dder"], [x, u, p, 0.0, du, dp])
            cases[f"{kind}{i}.dder0"] = (fns["dder0"], [x, u, p, 0.0, du, dp])
    from rnsfmu.bench import _panda_state
    from rnsfmu.controller.spatial import example_inputs, panda_law_functions
    from rnsfmu.plant.arms import arm_description
    from rnsfmu.plant.table import TablePlant
    from rnsfmu.controller.spatial import spatial_controller_vector
    args = example_inputs()
    for kind, fn in panda_law_functions().items():
        cases[f"bench.{kind}"] = (fn, args)
        for i, over in enumerate(LAW_SETS):               # the bare law on every branch, moved off the bench's state
            a = list(args)
            a[0] = a[0] + 0.05 * rng.normal(size=n)
            a[1] = a[1] + 0.3 * rng.normal(size=n)
            a[6] = spatial_controller_vector(**over)
            cases[f"law_{kind}{i}.eval"] = (fn, a)
    _, _, xs, tau, point = _panda_state()
    tp = TablePlant(arm_description("panda"), point=point)
    cases["bench.plant"] = (tp.step_function(1e-4, 10), [xs, tau, tp.values])
    return cases


def _evaluate(fn, args) -> list[list[float]]:
    out = fn(*args)
    out = out if isinstance(out, (list, tuple)) else [out]
    return [np.array(o, float).ravel(order="F").tolist() for o in out]


def _group(name: str) -> str:
    """The function a case evaluates ("rns3.output" -> "rns.output"): its cases share each output entry's scale."""
    head, key = name.split(".")
    return f"{head.rstrip('0123456789')}.{key}"


def _scales(ref: dict) -> dict:
    """{group: [per output, each entry's largest magnitude over the group's cases]} (a signal's scale over time in
    tests/test_build_identity.py)."""
    out: dict = {}
    for name, outs in ref.items():
        mags = [np.abs(np.asarray(o, float)) for o in outs]
        g = _group(name)
        out[g] = mags if g not in out else [np.maximum(a, b) for a, b in zip(out[g], mags)]
    return out


def _compare(name, got, ref, scales) -> float:
    """The largest difference of ``got`` from ``ref`` relative to each entry's scale; asserts <= RTOL (an entry
    that is 0 in every case, such as an off flag, must stay exactly 0)."""
    assert len(got) == len(ref), name
    worst = 0.0
    for k, (a, b, scale) in enumerate(zip(got, ref, scales[_group(name)])):
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape, (name, k)
        rel = np.abs(a - b) / np.maximum(scale, 1e-300)
        i = int(np.argmax(rel)) if rel.size else 0
        assert rel.size == 0 or rel[i] <= RTOL, f"{name} output {k}[{i}]: {a[i]!r} against {b[i]!r}"
        worst = max(worst, float(rel.max(initial=0.0)))
    return worst


@pytest.fixture(scope="module")
def cases():
    return _cases()


def test_the_reference_covers_every_case(cases):
    ref = json.loads(REF.read_text())
    assert set(ref["cases"]) == set(cases)


def test_panda_functions_unchanged(cases, record):
    ref = json.loads(REF.read_text())["cases"]
    scales = _scales(ref)
    worst = max(_compare(name, _evaluate(fn, args), ref[name], scales) for name, (fn, args) in cases.items())
    record("Panda functions vs before issue 21", {"max rel. difference": worst})


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        raise SystemExit("usage: python tests/test_panda_outputs.py --write")
    out = {name: _evaluate(fn, args) for name, (fn, args) in _cases().items()}
    REF.write_text(json.dumps({"cases": out}, separators=(",", ":")))
    print(f"wrote {REF} ({len(out)} cases, {REF.stat().st_size} bytes)")
