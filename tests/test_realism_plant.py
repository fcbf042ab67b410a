"""The plant as a real arm (issue 19): joint friction, joint stops, torque saturation and limit flags, a payload at
the TCP, the FCI gravity mode, and the sensor FMU of the spatial arms.

Every check is on the CasADi functions the FMUs are generated from (``TablePlant.functions()``), against an
independent evaluation: numpy for the friction formula, Pinocchio for the payload, the plant without the option for
the FCI mode; the FMU tests (built once, cached) are marked slow.
"""
from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from helpers import rel
from rnsfmu.plant.arms import arm_description
from rnsfmu.plant.description import panda_urdf_path
from rnsfmu.plant.recursive import RecursiveArm
from rnsfmu.plant.table import (JOINT_STOP_STIFFNESS, PANDA_FRICTION, TablePlant, friction_defaults,
                                payload_arm_parameters, plane_contact)

GAZ = {"phi1": [0.54615, 0.87224, 0.64068, 1.2794, 0.83904, 0.30301, 0.56489],
       "phi2": [5.1181, 9.0657, 10.136, 5.5903, 8.3469, 17.133, 10.336],
       "phi3": [0.039533, 0.025882, -0.046070, 0.036194, 0.026226, -0.021047, 0.0035526]}
FREE = {"surface.point_z": -10.0, "surface.unilateral": 1.0}      # the table 10 m below: no contact
PAYLOAD = {"payload.mass": 0.5, "payload.com_x": 0.01, "payload.com_y": -0.02, "payload.com_z": 0.03,
           "payload.ixx": 2e-3, "payload.iyy": 3e-3, "payload.izz": 1.5e-3, "payload.ixy": 1e-4,
           "payload.ixz": -2e-4, "payload.iyz": 5e-5}


@pytest.fixture(scope="module")
def panda():
    desc = arm_description("panda")
    plant = TablePlant(desc)
    return desc, plant, plant.functions()


def _state(desc, rng, speed=1.0):
    return np.r_[np.asarray(desc.q0, float) + rng.uniform(-0.3, 0.3, desc.n), rng.normal(0, speed, desc.n)]


def _out(F, x, tau, q):
    return {k: np.array(v).ravel() for k, v in F["outputs"].call({"x": x, "tau": tau, "q": q}).items()}


def _qdd(F, x, tau, q):
    return np.array(F["ode"](x, tau, q)).ravel()[len(tau):]


# ------------------------------------------------------------------------------------------------ defaults
def test_defaults_are_the_plant_without_options(panda):
    """Every option off (the defaults): the ODE is bit for bit the articulated-body dynamics under the commanded
    torque and the contact wrench, built here directly from RecursiveArm and plane_contact."""
    desc, plant, F = panda
    rec = RecursiveArm(desc)
    th, thd, tau, q = (ca.SX.sym(s, desc.n) for s in ("th", "thd", "tau", "qq"))
    qq = ca.SX.sym("q", plant.nq)
    p = qq[:plant.arm.np]
    par = rec.unpack(p)
    pose = rec.pose(th, par)
    V, _ = rec.velocities(th, thd, pose)
    v, w = V[-1]
    vel = pose.R[-1] @ (v + ca.vertcat(w[1] * par["ee"][2] - w[2] * par["ee"][1],
                                       w[2] * par["ee"][0] - w[0] * par["ee"][2],
                                       w[0] * par["ee"][1] - w[1] * par["ee"][0]))
    env = {pp.name: qq[plant.arm.np + i] for i, pp in enumerate(plant.env_params)}
    c = plane_contact(pose.p_ee, vel, env)
    ref = ca.Function("ref", [th, thd, tau, qq], [rec.aba(th, thd, tau, par, pose, c["wrench"])], {"cse": True})
    rng = np.random.default_rng(1)
    qv = plant.values.copy()
    qv[plant.names.index("surface.point_z")] += 0.002            # pressing
    for _ in range(5):
        x = _state(desc, rng)
        tau = rng.normal(0, 3, desc.n)
        assert np.array_equal(_qdd(F, x, tau, qv), np.array(ref(x[:7], x[7:], tau, qv)).ravel())
        o = _out(F, x, tau, qv)
        assert np.array_equal(o["tau_motor"], tau) and not o["tau_friction"].any()
        assert o["limit_contact"][0] == 0 and o["torque_saturated"][0] == 0


def test_parameter_names_and_defaults(panda):
    desc, plant, _ = panda
    v = dict(zip(plant.names, plant.values))
    for key in ("phi1", "phi2", "phi3"):
        assert [v[f"joint_friction.{key}[{k}]"] for k in range(1, 8)] == GAZ[key] == list(PANDA_FRICTION[key])
    assert all(v[f"joint_friction.viscous[{k}]"] == 0 for k in range(1, 8))
    for name in ("fci_gravity", "fci_gravity.payload", "torque_saturation.on", "joint_friction.on", "joint_stop.on",
                 "payload.mass", "payload.com_x", "payload.ixx", "payload.iyz"):
        assert v[name] == 0.0, name
    assert v["joint_stop.stiffness"] == JOINT_STOP_STIFFNESS
    assert v["fci_gravity.period"] == 1e-3                                   # the robot's 1 kHz loop
    from rnsfmu.scenarios import ScenarioError, load_scenario
    with pytest.raises(ScenarioError, match="fci_gravity.period = -0.001 s is outside its valid range"):
        load_scenario("panda-os", **{"fci_gravity.period": -1e-3})
    # other arms: friction zero unless given
    other = friction_defaults(arm_description("paper3r"))
    assert all(v == 0.0 for vals in other.values() for v in vals) and len(other["phi1"]) == 3


# ------------------------------------------------------------------------------------------------ friction
def test_joint_friction_is_the_formula_and_opposes_motion(panda):
    """tau_friction equals an independent numpy evaluation of Gaz et al.'s formula plus viscous, and the ODE under
    friction equals the ODE without it under tau - tau_f (friction is subtracted from the applied torque)."""
    desc, plant, F = panda
    rng = np.random.default_rng(4)
    visc = rng.uniform(0.0, 0.5, 7)
    on = plant.vector(**FREE, **{"joint_friction.on": 1}, **{f"joint_friction.viscous[{k}]": visc[k - 1]
                                                             for k in range(1, 8)})
    off = plant.vector(**FREE)
    p1, p2, p3 = (np.array(GAZ[k]) for k in ("phi1", "phi2", "phi3"))
    for speed in (0.01, 0.3, 2.0):
        x = _state(desc, rng, speed)
        qd = x[7:]
        expect = p1 / (1 + np.exp(-p2 * (qd + p3))) - p1 / (1 + np.exp(-p2 * p3)) + visc * qd
        tau = rng.normal(0, 5, 7)
        o = _out(F, x, tau, on)
        assert rel(o["tau_friction"], expect) < 1e-13
        assert rel(_qdd(F, x, tau, on), _qdd(F, x, tau - expect, off)) < 1e-12
    # it opposes motion: at |qd| = 0.5 rad/s the friction torque has the sign of qd, zero at rest
    for s in (1.0, -1.0):
        x = np.r_[desc.q0, s * 0.5 * np.ones(7)]
        assert np.all(np.sign(_out(F, x, np.zeros(7), on)["tau_friction"]) == s)
    assert not _out(F, np.r_[desc.q0, np.zeros(7)], np.zeros(7), on)["tau_friction"].any()
    # the Panda's largest Coulomb level phi1 (1 - 1/(1+exp(-phi2 phi3))) ~ phi1 / 2 at speed
    fast = _out(F, np.r_[desc.q0, 3 * np.ones(7)], np.zeros(7), on)["tau_friction"] - visc * 3
    assert np.allclose(fast, p1 / (1 + np.exp(-p2 * (3 + p3))) - p1 / (1 + np.exp(-p2 * p3)))


# ------------------------------------------------------------------------------------------------ stops, limits
def _drive(F, x, tau, q, h, steps):
    rk4 = F["rk4"]
    worst = []
    for _ in range(steps):
        x = np.array(rk4(x, tau, q, h)).ravel()
        worst.append(x.copy())
    return np.array(worst)


@pytest.mark.parametrize("k, side", [(7, +1), (2, -1)])
def test_joint_driven_against_its_stop_at_its_effort_stays_within_10_mrad(panda, k, side):
    """FCI gravity holds the arm; joint k gets its full effort towards a stop 5 mrad away; 0.3 s at the 0.1 ms
    substep (it hits the stop and settles): it never goes more than 0.01 rad past the stop, settles at the static
    deflection effort / K, the stop flag is up (all seven joints: the FMU test)."""
    desc, plant, F = panda
    j = desc.joints[k - 1]
    limit = j.upper if side > 0 else j.lower
    th = np.array(desc.q0, float)
    th[k - 1] = limit - side * 0.005
    q = plant.vector(**FREE, **{"joint_stop.on": 1, "fci_gravity": 1})
    tau = np.zeros(7)
    tau[k - 1] = side * j.effort
    xs = _drive(F, np.r_[th, np.zeros(7)], tau, q, 1e-4, 3000)
    past = side * (xs[:, k - 1] - limit)
    assert past.max() > 0                                    # it reached the stop
    assert past.max() < 0.01, past.max()
    assert abs(past[-1] - j.effort / JOINT_STOP_STIFFNESS) < 2e-5, past[-1]     # settled at the static deflection
    o = _out(F, xs[-1], tau, q)
    assert o["joint_stop_active"][k - 1] == 1 and o["limit_contact"][0] >= 1


def test_stop_off_lets_the_joint_through(panda):
    desc, plant, F = panda
    j = desc.joints[6]
    th = np.array(desc.q0, float)
    th[6] = j.upper - 0.005
    q = plant.vector(**FREE, **{"fci_gravity": 1})
    tau = np.zeros(7)
    tau[6] = j.effort
    xs = _drive(F, np.r_[th, np.zeros(7)], tau, q, 1e-4, 300)
    assert xs[-1, 6] - j.upper > 0.05
    assert _out(F, xs[-1], tau, q)["limit_contact"][0] == 0          # no stop: no flag


def test_stop_is_unilateral_and_spring_damper(panda):
    """Inside the range no stop torque; past it -K (q - upper) - D qd, and the damper never pulls."""
    desc, plant, F = panda
    K, D = 2e4, 30.0
    q = plant.vector(**FREE, **{"joint_stop.on": 1, "joint_stop.stiffness": K, "joint_stop.damping": D})
    qoff = plant.vector(**FREE)
    j = desc.joints[0]
    for pen, qd, expect in ((0.001, 0.1, -(K * 0.001 + D * 0.1)), (0.001, -1.0, 0.0), (-0.01, 1.0, 0.0)):
        th = np.array(desc.q0, float)
        th[0] = j.upper + pen
        x = np.r_[th, qd, np.zeros(6)]
        stop = np.zeros(7)
        stop[0] = expect
        assert rel(_qdd(F, x, np.zeros(7), q), _qdd(F, x, stop, qoff)) < 1e-12
    th = np.array(desc.q0, float)
    th[0] = j.lower - 0.002
    x = np.r_[th, -0.2, np.zeros(6)]
    stop = np.zeros(7)
    stop[0] = K * 0.002 + D * 0.2
    assert rel(_qdd(F, x, np.zeros(7), q), _qdd(F, x, stop, qoff)) < 1e-12


def test_stop_is_stable_at_the_substep(panda):
    """Each joint at its upper stop (FCI gravity on: no falling mode), the linearised plant's eigenvalues lambda at
    the 0.1 ms substep: |lambda| h < 1 and RK4's amplification |R(lambda h)| <= 1 + 1e-5 per step (what is
    above 1 is the arm's own slow motion under the 1e-4 N m of the stop at this state, not the stop)."""
    desc, plant, F = panda
    x, tau, qs = ca.SX.sym("x", 14), ca.SX.sym("t", 7), ca.SX.sym("q", plant.nq)
    J = ca.Function("J", [x, tau, qs], [ca.jacobian(F["ode"](x, tau, qs), x)])
    q = plant.vector(**FREE, **{"joint_stop.on": 1, "fci_gravity": 1})
    worst, amp = 0.0, 0.0
    for k, j in enumerate(desc.joints):
        th = np.array(desc.q0, float)
        th[k] = j.upper + 1e-9              # in contact, at (nearly) an equilibrium
        z = 1e-4 * np.linalg.eigvals(np.array(J(np.r_[th, np.zeros(7)], np.zeros(7), q)))
        worst = max(worst, np.abs(z).max())
        amp = max(amp, np.abs(1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24).max())
    assert worst < 1.0 and amp <= 1 + 1e-5, (worst, amp)      # no mode grows faster than 0.1 1/s


def test_torque_saturation_and_flags(panda):
    desc, plant, F = panda
    eff = np.array([j.effort for j in desc.joints])
    vel = np.array([j.velocity for j in desc.joints])
    tau = 1.5 * eff * np.array([1, -1, 1, -1, 1, -1, 1]) * np.r_[1, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5]
    x = np.r_[desc.q0, np.zeros(7)]
    off = _out(F, x, tau, plant.vector(**FREE))
    on = _out(F, x, tau, plant.vector(**FREE, **{"torque_saturation.on": 1}))
    assert np.array_equal(off["tau_motor"], tau) and off["torque_saturated"][0] == 1     # flagged, not clipped
    assert np.array_equal(on["tau_motor"], np.clip(tau, -eff, eff)) and on["torque_saturated"][0] == 1
    assert _out(F, x, 0.5 * eff, plant.vector(**FREE))["torque_saturated"][0] == 0
    q = plant.vector(**FREE, **{"torque_saturation.on": 1})
    assert rel(_qdd(F, x, tau, q), _qdd(F, x, np.clip(tau, -eff, eff), plant.vector(**FREE))) < 1e-14
    xs = np.r_[desc.q0, 0.9 * vel]
    assert _out(F, xs, np.zeros(7), q)["velocity_limit"][0] == 0
    xs[7 + 5] = -1.01 * vel[5]
    assert _out(F, xs, np.zeros(7), q)["velocity_limit"][0] == 1


# ------------------------------------------------------------------------------------------------ payload
def _pin_panda(payload: dict | None):
    pin = pytest.importorskip("pinocchio")
    full = pin.buildModelFromUrdf(str(panda_urdf_path()))
    locked = [full.getJointId(n) for n in ("panda_finger_joint1", "panda_finger_joint2")]
    model = pin.buildReducedModel(full, locked, pin.neutral(full))
    model.gravity.linear = np.array([0.0, 0.0, -9.81])
    if payload:
        fid = model.getFrameId("panda_hand_tcp")
        frame = model.frames[fid]
        I = np.array([[payload["payload.ixx"], payload["payload.ixy"], payload["payload.ixz"]],
                      [payload["payload.ixy"], payload["payload.iyy"], payload["payload.iyz"]],
                      [payload["payload.ixz"], payload["payload.iyz"], payload["payload.izz"]]])
        com = np.array([payload[f"payload.com_{a}"] for a in "xyz"])
        model.appendBodyToJoint(frame.parentJoint, pin.Inertia(payload["payload.mass"], com, I), frame.placement)
    return pin, model, model.createData()


def test_payload_equals_pinocchio_with_the_body_appended(panda):
    """With a payload at the TCP the plant's gravity torque and forward dynamics equal Pinocchio's of the URDF arm
    with that body appended at panda_hand_tcp; the FCI compensation includes it only with fci_gravity.payload."""
    desc, plant, F = panda
    pin, model, data = _pin_panda(PAYLOAD)
    _, bare, bdata = _pin_panda(None)
    q = plant.vector(**FREE, **PAYLOAD)
    rng = np.random.default_rng(7)
    for _ in range(4):
        x = _state(desc, rng)
        th, thd = x[:7], x[7:]
        g = pin.computeGeneralizedGravity(model, data, th)
        g_bare = pin.computeGeneralizedGravity(bare, bdata, th)
        assert rel(g, g_bare) > 1e-3                            # the payload matters
        fci = _out(F, x, np.zeros(7), plant.vector(**FREE, **PAYLOAD, **{"fci_gravity": 1, "fci_gravity.payload": 1}))
        assert rel(fci["tau_motor"], g) < 1e-10
        fci_arm = _out(F, x, np.zeros(7), plant.vector(**FREE, **PAYLOAD, **{"fci_gravity": 1}))
        assert rel(fci_arm["tau_motor"], g_bare) < 1e-10
        tau = rng.normal(0, 5, 7)
        assert rel(_qdd(F, x, tau, q), pin.aba(model, data, th, thd, tau)) < 1e-9
    # at rest under the payload's gravity torque the arm stays still
    x = np.r_[desc.q0, np.zeros(7)]
    assert np.abs(_qdd(F, x, pin.computeGeneralizedGravity(model, data, np.asarray(desc.q0, float)), q)).max() < 1e-9


def test_payload_merged_model_and_expanded_dynamics(panda):
    """The payload merged into the last link's parameters (payload_arm_parameters, what a controller that knows its
    payload uses) and the expanded-matrix plant agree with the recursive plant."""
    desc, plant, F = panda
    pin, model, data = _pin_panda(PAYLOAD)
    I = np.array([[PAYLOAD["payload.ixx"], PAYLOAD["payload.ixy"], PAYLOAD["payload.ixz"]],
                  [PAYLOAD["payload.ixy"], PAYLOAD["payload.iyy"], PAYLOAD["payload.iyz"]],
                  [PAYLOAD["payload.ixz"], PAYLOAD["payload.iyz"], PAYLOAD["payload.izz"]]])
    merged = payload_arm_parameters(desc, plant.arm.layout.values, {
        "mass": PAYLOAD["payload.mass"], "com": [PAYLOAD[f"payload.com_{a}"] for a in "xyz"], "inertia": I})
    rng = np.random.default_rng(8)
    x = _state(desc, rng)
    tau = rng.normal(0, 5, 7)
    q_merged = plant.vector(**FREE)
    q_merged[:plant.arm.np] = merged
    assert rel(_qdd(F, x, tau, q_merged), pin.aba(model, data, x[:7], x[7:], tau)) < 1e-9
    expanded = TablePlant(desc, dynamics="expanded").functions()
    q = plant.vector(**FREE, **PAYLOAD)
    assert rel(_qdd(expanded, x, tau, q), _qdd(F, x, tau, q)) < 1e-9
    assert np.array_equal(payload_arm_parameters(desc, plant.arm.layout.values, {"mass": 0.0}),
                          plant.arm.layout.values)


# ------------------------------------------------------------------------------------------------ FCI gravity
def test_fci_gravity_equals_explicit_compensation(panda):
    """FCI mode (the plant adds g(q) of its model) under tau - g equals the plain plant under tau, to 1e-9; with a
    payload configured on the robot (fci_gravity.payload) likewise with the payload's gravity."""
    desc, plant, F = panda
    rec = RecursiveArm(desc)
    th, p = ca.SX.sym("th", 7), ca.SX.sym("p", plant.arm.np)
    g_fn = ca.Function("g", [th, p], [rec.gravity_vector(th, p)])
    rng = np.random.default_rng(9)
    pin, model, data = _pin_panda(PAYLOAD)
    for extra, with_payload in (({}, False), (PAYLOAD, True)):
        q_plain = plant.vector(**FREE, **extra)
        q_fci = plant.vector(**FREE, **extra, **{"fci_gravity": 1, "fci_gravity.payload": float(with_payload)})
        for _ in range(3):
            x = _state(desc, rng)
            if with_payload:
                g = pin.computeGeneralizedGravity(model, data, x[:7])
            else:
                g = np.array(g_fn(x[:7], plant.arm.layout.values)).ravel()
            tau = rng.normal(0, 5, 7) + g
            a = _qdd(F, x, tau - g, q_fci)
            b = _qdd(F, x, tau, q_plain)
            assert np.abs(a - b).max() < 1e-9 * max(1.0, np.abs(b).max()), np.abs(a - b).max()
            assert rel(_out(F, x, tau - g, q_fci)["tau_motor"], tau) < 1e-12


def _loop_run(F, plant, q, x, taus, h, substeps_per_sample):
    """The plant's substeps (``substep``) from x under the torque sequence ``taus`` (one per sample, held), as the
    FMU's doSteps take them: (states [theta; theta_dot; r] at every substep start, the substeps' start times)."""
    xr = np.r_[x, np.array(F["loop_init"](x[:plant.n], q)).ravel()]
    xs, ts = [], []
    for k, tau in enumerate(taus):
        for i in range(substeps_per_sample):
            t = k * substeps_per_sample * h + i * h
            xs.append(xr)
            ts.append(t)
            xr = np.array(F["substep"](xr, tau, q, t, h)).ravel()
    xs.append(xr)
    return np.array(xs), np.array(ts)


def test_robot_loop_off_or_continuous_is_the_plant_as_before(panda):
    """``fci_gravity`` = 0 (any period) or ``fci_gravity.period`` = 0 (continuous): ``substep`` is ``rk4`` and
    ``loop_outputs`` is ``outputs``, bit for bit, and the loop state is never sampled (Model Exchange's case)."""
    desc, plant, F = panda
    rng = np.random.default_rng(21)
    for fci, period in ((0.0, 1e-3), (0.0, 0.0), (1.0, 0.0)):
        q = plant.vector(**{"fci_gravity": fci, "fci_gravity.period": period, "joint_friction.on": 1,
                            "torque_saturation.on": 1})
        q[plant.names.index("surface.point_z")] += 0.002
        x = _state(desc, rng)
        taus = rng.normal(0, 20, (3, 7))
        xs, _ = _loop_run(F, plant, q, x, taus, 1e-4, 4)
        xp = x
        for k, tau in enumerate(taus):
            for i in range(4):
                o_loop = F["loop_outputs"](xs[4 * k + i], tau, q)
                o = F["outputs"](xp, tau, q)
                assert all(np.array_equal(np.array(a), np.array(b)) for a, b in zip(o_loop, o))
                xp = np.array(F["rk4"](xp, tau, q, 1e-4)).ravel()
                assert np.array_equal(xs[4 * k + i + 1][:14], xp), (fci, period, k, i)
        assert not xs[:, 14 + 8].any()                               # never sampled
        assert np.array_equal(xs[-1, 14:21], np.array(F["fci_compensation"](x[:7], q)).ravel())   # r = loop_init


@pytest.mark.parametrize("period, ticks", [(1e-3, [0, 10, 20, 30]), (3e-4, [0, 3, 6, 9, 12, 15, 18, 21, 24, 27, 30]),
                                           (2.4e-4, [0, 2, 5, 7, 10, 12, 14, 17, 19, 22, 24, 26, 29])])
def test_robot_loop_holds_g_of_each_tick(panda, period, ticks):
    """``fci_gravity`` = 1, period T: g_FCI is computed at the substep that starts nearest each tick m T (the first
    at or after m T - h/2; the grid does not drift) from the q of that instant, and held: every substep is rk4
    under tau + g_held with the plant's continuous compensation off; g_held is the arm's gravity torque at the
    tick's q (independent RecursiveArm.gravity_vector)."""
    desc, plant, F = panda
    rec = RecursiveArm(desc)
    th, p = ca.SX.sym("th", 7), ca.SX.sym("p", plant.arm.np)
    g_fn = ca.Function("g", [th, p], [rec.gravity_vector(th, p)])
    q = plant.vector(**FREE, **{"fci_gravity": 1, "fci_gravity.period": period})
    q_off = plant.vector(**FREE)
    rng = np.random.default_rng(22)
    x = _state(desc, rng, 1.0)
    h = 1e-4
    xs, ts = _loop_run(F, plant, q, x, rng.normal(0, 5, (3, 7)), h, 10)      # 3 ms of 1 ms samples
    g_held, t_next = xs[:, 14:21], xs[:, 21]
    ticked = [i for i in range(len(ts)) if t_next[i + 1] != t_next[i]]          # substep i started with a tick
    assert ticked == [i for i in ticks if i < len(ts)], ticked
    assert xs[0, 22] == 0 and np.all(xs[1:, 22] == 1)                           # sampled from the first substep on
    for i in range(len(ts)):
        if i in ticked:
            assert rel(g_held[i + 1], np.array(g_fn(xs[i][:7], plant.arm.layout.values)).ravel()) < 1e-12
            assert abs(t_next[i + 1] - (ticked.index(i) + 1) * period) < 1e-15       # the next tick, on the grid
        else:
            assert np.array_equal(g_held[i + 1], g_held[i])                      # held between ticks
    for i in range(len(ts)):
        tau = rng.normal(0, 5, 7)
        a = np.array(F["substep"](xs[i], tau, q, ts[i], h)).ravel()
        b = np.array(F["rk4"](xs[i][:14], tau + a[14:21], q_off, h)).ravel()
        assert np.array_equal(a[:14], b)
        o = _out(F, xs[i][:14], tau + xs[i][14:21], q_off)
        o_loop = {k: np.array(v).ravel() for k, v in F["loop_outputs"].call({"xr": xs[i], "tau": tau, "q": q}).items()}
        assert all(np.array_equal(o[k], o_loop[k]) for k in o)
    # the held compensation is not the continuous one (the arm moves at ~1 rad/s)
    q_cont = plant.vector(**FREE, **{"fci_gravity": 1, "fci_gravity.period": 0.0})
    xc, _ = _loop_run(F, plant, q_cont, x, np.zeros((3, 7)), h, 10)
    xh, _ = _loop_run(F, plant, q, x, np.zeros((3, 7)), h, 10)
    assert np.abs(xc[-1, :14] - xh[-1, :14]).max() > 1e-7


def test_plant_fmu_spec_state_and_model_exchange(panda):
    """The plant FMU's functions (table_plant_spec): x = [theta; theta_dot; tau_held; r]; init from theta0; with
    ``fci_gravity`` = 0 its step and outputs are what they were before the robot loop existed ([rk4; u] and
    outputs under tau_held), bit for bit; Model Exchange: the derivatives are ``ode`` (continuous compensation),
    fmi2NewDiscreteStates sets tau_held and keeps r (never sampled)."""
    from rnsfmu.fmu.spatial_models import table_plant_spec
    desc, plant, F = panda
    spec = table_plant_spec(plant, "rnsfmu_panda_plant")
    names = [v.name for v in spec.parameters]
    p = np.array([v.start for v in spec.parameters], float)
    nq = plant.nq
    assert spec.n_states == 3 * 7 + 9 and spec.n_cstates == 14
    x0 = np.array(spec.init(p)).ravel()
    assert np.array_equal(x0[:7], desc.q0) and not x0[7:21].any() and not x0[28:].any()
    rng = np.random.default_rng(23)
    p[names.index("surface.point_z")] += 0.002
    for fci in (0.0, 1.0):
        p[names.index("fci_gravity")] = fci
        r0 = np.array(F["loop_init"](x0[:7], p[:nq])).ravel()
        assert np.array_equal(np.array(spec.init(p)).ravel()[21:], r0)
        x = np.r_[_state(desc, rng), rng.normal(0, 5, 7), r0]
        u = rng.normal(0, 5, 7)
        xn = np.array(spec.step(x, u, p, 0.0, 1e-4)).ravel()
        y = np.array(spec.output(xn, u, p, 1e-4)).ravel()
        if fci == 0:
            assert np.array_equal(xn[:14], np.array(F["rk4"](x[:14], u, p[:nq], 1e-4)).ravel())
            assert np.array_equal(y, np.concatenate([np.array(v).ravel() for v in F["outputs"](xn[:14], u, p[:nq])]))
        else:
            assert xn[-1] == 1 and rel(xn[21:28], np.array(F["fci_compensation"](x[:7], p[:nq])).ravel()) < 1e-15
        assert np.array_equal(xn[14:21], u)                          # tau_held: the torque of this step
        xd = np.array(spec.derivatives(x, u, p, 0.0)).ravel()
        assert np.array_equal(xd, np.array(F["ode"](x[:14], u, p[:nq])).ravel())
        xe = np.array(spec.event_update(xn, 2 * u, p, 0.0)).ravel()
        assert np.array_equal(xe[:14], xn[:14]) and np.array_equal(xe[14:21], 2 * u)
        assert np.array_equal(xe[21:], xn[21:])


# ------------------------------------------------------------------------------------------------ the arm sensor
def _sensor_run(n, params: dict, inputs, t0=0.0, h=1e-3):
    """The arm sensor's outputs over a sequence of input samples, as the FMU computes them (output at t_k, then
    the step to t_k+1)."""
    from rnsfmu.fmu.sensor_model import arm_sensor_functions, arm_sensor_values
    F = arm_sensor_functions(n)
    v = arm_sensor_values(params)
    p = np.array([v[k] for k in ("encoder.resolution", "qd_filter.time_constant", "noise.theta_dot_std",
                                 "noise.f_std", "noise.seed", "delay.samples")])
    x = np.array(F["init"](p)).ravel()
    out = []
    for k, u in enumerate(inputs):
        t = t0 + k * h
        out.append(np.array(F["output"](x, u, p, t)).ravel())
        x = np.array(F["step"](x, u, p, t, h)).ravel()
    return np.array(out)


def test_arm_sensor_zero_settings_pass_through():
    rng = np.random.default_rng(11)
    u = rng.normal(0, 1, (20, 15))
    assert np.array_equal(_sensor_run(7, {}, u), u)


def test_arm_sensor_quantisation_filter_noise_delay():
    rng = np.random.default_rng(12)
    n, N = 7, 30
    u = np.c_[rng.uniform(-2, 2, (N, n)), np.ones((N, n)), np.full(N, 10.0)]
    u[0, n:2 * n] = 0.0                                        # the velocity steps from 0 to 1 after sample 0
    res = 2 * np.pi / 2 ** 16
    y = _sensor_run(n, {"encoder.resolution": res}, u)
    assert np.array_equal(y[:, :n], res * np.floor(u[:, :n] / res + 0.5)) and np.abs(y[:, :n] - u[:, :n]).max() <= res / 2
    assert np.array_equal(y[:, n:], u[:, n:])
    T, h = 5e-3, 1e-3
    y = _sensor_run(n, {"qd_filter.time_constant": T}, u)
    k = np.arange(N)
    expect = np.where(k == 0, 0.0, 1 - np.exp(-k * h / T))    # the first-order step response at the samples
    assert np.abs(y[:, n] - expect).max() < 1e-14
    y = _sensor_run(n, {"noise.f_std": 0.5, "noise.seed": 3}, u)
    e = y[:, 2 * n] - 10.0
    assert 0.2 < e.std() < 0.9 and np.array_equal(y[:, :2 * n], u[:, :2 * n])
    assert np.array_equal(_sensor_run(n, {"noise.f_std": 0.5, "noise.seed": 3}, u), y)      # reproducible
    for d in (1, 3):
        y = _sensor_run(n, {"delay.samples": d}, u)
        assert np.array_equal(y[d:], u[:-d]) and np.array_equal(y[:d], np.repeat(u[:1], d, axis=0))


def test_arm_sensor_refuses_bad_settings():
    from rnsfmu.fmu.sensor_model import arm_sensor_values
    for bad, why in (({"delay.samples": 1.5}, "whole number"), ({"delay.samples": 11}, "outside"),
                     ({"encoder.resolution": -1}, "outside"), ({"qd_filter.tau": 1}, "unknown"),
                     ({"noise.f_std": float("nan")}, "not finite")):
        with pytest.raises(ValueError, match=why):
            arm_sensor_values(bad)


def test_scenario_sensor_entries():
    from rnsfmu.scenarios import ScenarioError, load_scenario
    s = load_scenario("panda-os", **{"sensor.delay.samples": 1, "encoder.resolution": 1e-5})
    assert s.settings["sensor"]["delay.samples"] == 1 and s.settings["sensor"]["encoder.resolution"] == 1e-5
    assert "sensor" not in load_scenario("panda-os").settings
    with pytest.raises(ScenarioError, match="whole number"):
        load_scenario("panda-os", **{"sensor.delay.samples": 0.5})
    from rnsfmu import engines
    from rnsfmu.ssp import SSPError
    with pytest.raises(SSPError, match="reference simulation does not model"):
        engines.run_reference(s)


# ------------------------------------------------------------------------------------------------ FMUs (slow)
SHORT = {"stop_time": 0.3}


@pytest.fixture(scope="module")
def panda_fmus():
    from pathlib import Path
    from rnsfmu.fmu.spatial_models import build_arm
    return build_arm(arm_description("panda"), Path(__file__).resolve().parents[1] / "build" / "fmus", name="panda")


@pytest.mark.slow
def test_plant_fmu_every_joint_against_its_stops(panda_fmus, tmp_path):
    """The plant FMU (joint_stop.on, FCI gravity holding the arm, 1 ms communication steps of 0.1 ms substeps):
    each joint in turn driven at its full effort into its upper and its lower stop from 0.05 rad away, 0.3 s: never
    more than 0.01 rad past the stop; the flags report it."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    fmu = panda_fmus["rnsfmu_panda_plant"]
    md = read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    where = extract(fmu, str(tmp_path / "x"))
    desc = arm_description("panda")
    worst = 0.0
    for k, j in enumerate(desc.joints, start=1):
        for side in (+1, -1):
            limit = j.upper if side > 0 else j.lower
            th = np.array(desc.q0, float)
            th[k - 1] = limit - side * 0.05
            s = FMU2Slave(guid=md.guid, unzipDirectory=where, modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName=f"j{k}{side}")
            s.instantiate()
            s.setupExperiment(startTime=0.0)
            s.setReal([vr["surface.point_z"]], [-10.0])                 # the table far below: no contact
            s.setBoolean([vr["joint_stop.on"], vr["fci_gravity"], vr["surface.unilateral"]], [True, True, True])
            s.setReal([vr[f"theta0[{i}]"] for i in range(1, 8)], list(th))
            s.enterInitializationMode()
            s.exitInitializationMode()
            s.setReal([vr[f"tau[{k}]"]], [side * j.effort])
            past = []
            for step in range(300):
                s.doStep(step * 1e-3, 1e-3)
                past.append(side * (s.getReal([vr[f"theta[{k}]"]])[0] - limit))
            flags = s.getReal([vr[f"joint_stop_active[{k}]"], vr["limit_contact"]])
            s.terminate()
            s.freeInstance()
            assert max(past) > 0 and max(past) < 0.01, (k, side, max(past))
            assert flags[0] == 1 and flags[1] >= 1
            worst = max(worst, max(past))
    assert worst > 1e-3                                  # a real impact, not a gentle touch


@pytest.mark.slow
@pytest.mark.parametrize("H", [1e-3, 5e-3])
def test_plant_fmu_holds_the_fci_compensation_as_the_casadi_substeps(panda_fmus, tmp_path, H, record):
    """The plant FMU in FCI mode (period 1 ms, 0.1 ms substeps), communication steps of 1 ms (a tick at each
    doStep's first substep) and 5 ms (ticks inside a doStep), under a random torque sequence for 50 ms: theta,
    theta_dot and tau_motor equal the CasADi substeps (``substep``, ``loop_outputs``) to 1e-9."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    desc = arm_description("panda")
    plant = TablePlant(desc)
    F = plant.functions()
    fmu = panda_fmus["rnsfmu_panda_plant"]
    md = read_model_description(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU2Slave(guid=md.guid, unzipDirectory=extract(fmu, str(tmp_path / "x")),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="fci")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.setReal([vr["surface.point_z"]], [-10.0])
    s.setBoolean([vr["fci_gravity"], vr["surface.unilateral"]], [True, True])
    s.enterInitializationMode()
    s.exitInitializationMode()
    q = plant.vector(**FREE, **{"fci_gravity": 1})
    rng = np.random.default_rng(24)
    taus = rng.normal(0, 3, (int(round(0.05 / H)), 7))
    S = int(round(H / 1e-4))
    xs, _ = _loop_run(F, plant, q, np.r_[desc.q0, np.zeros(7)], taus, 1e-4, S)
    names = [f"theta[{k}]" for k in range(1, 8)] + [f"theta_dot[{k}]" for k in range(1, 8)]
    motor = [f"tau_motor[{k}]" for k in range(1, 8)]
    t, worst = 0.0, 0.0
    for k, tau in enumerate(taus):
        s.setReal([vr[f"tau[{j}]"] for j in range(1, 8)], list(tau))
        s.doStep(t, H)
        t += H
        xr = xs[(k + 1) * S]
        got = np.array(s.getReal([vr[n] for n in names + motor]))
        want = np.r_[xr[:14], np.array(F["loop_outputs"].call({"xr": xr, "tau": tau, "q": q})["tau_motor"]).ravel()]
        worst = max(worst, float(np.abs(got - want).max() / max(1.0, np.abs(want).max())))
    s.terminate()
    s.freeInstance()
    record(f"plant FMU vs CasADi substeps, FCI held, H = {H}", {"max rel. difference": worst,
                                                                "max |theta_dot| rad/s": np.abs(xs[:, 7:14]).max()})
    assert np.abs(xs[-1, 7:14]).max() > 0.1                      # the arm moved
    assert worst < 1e-9, worst


@pytest.mark.slow
def test_fmu_closed_loop_in_fci_mode_equals_the_reference(panda_fmus, tmp_path, record):
    """panda-os with the FCI convention through fmpy (Gauss-Seidel) equals the reference simulation to 1e-9 of each
    column's scale: the plant FMU ticks its robot loop as the reference does."""
    from rnsfmu import engines
    from rnsfmu.scenarios import load_scenario
    from rnsfmu.families.spatial.study import simulate
    s = load_scenario("panda-os", stop_time=0.3, fci_gravity=1)
    ref = simulate(s, progress=False)
    got = engines.run_ssp(engines.pack(s, panda_fmus["rnsfmu_panda_plant"].parent, tmp_path), "gauss-seidel")
    assert got.columns == ref.columns and got.data.shape == ref.data.shape
    scale = np.maximum(1.0, np.max(np.abs(ref.data), axis=0))
    err = np.max(np.abs(got.data - ref.data), axis=0) / scale
    record("panda-os FCI: fmpy vs reference", {"max rel. difference": float(err.max())})
    assert err.max() < 1e-9, f"{ref.columns[int(np.argmax(err))]} differs by {err.max():.3g}"


@pytest.mark.slow
def test_spatial_system_with_a_pass_through_sensor_equals_the_one_without(panda_fmus, tmp_path):
    """The same scenario with the sensor FMU at zero settings between plant and controller (Gauss-Seidel) gives
    the same table as without it, bit for bit; with a one-sample sensor delay it differs."""
    from rnsfmu import engines
    from rnsfmu.scenarios import load_scenario
    from rnsfmu.families.spatial.system import build_spatial_ssp
    from rnsfmu.fmu.builder import build_fmu
    from rnsfmu.fmu.sensor_model import arm_sensor_spec
    fmu_dir = panda_fmus["rnsfmu_panda_plant"].parent
    build_fmu(arm_sensor_spec(7), fmu_dir)
    plain = load_scenario("panda-os", **SHORT)
    with_sensor = load_scenario("panda-os", **SHORT, **{"sensor.noise.seed": 0})
    delayed = load_scenario("panda-os", **SHORT, **{"sensor.delay.samples": 1})
    a = engines.run_ssp(build_spatial_ssp(plain, fmu_dir, tmp_path / "a"), "gauss-seidel")
    b = engines.run_ssp(build_spatial_ssp(with_sensor, fmu_dir, tmp_path / "b"), "gauss-seidel")
    c = engines.run_ssp(build_spatial_ssp(delayed, fmu_dir, tmp_path / "c"), "gauss-seidel")
    assert a.columns == b.columns and np.array_equal(a.data, b.data)
    assert not np.array_equal(a.data, c.data)
    assert "sensor.theta[1]" in b.raw.columns


def _fci_runs(name, **extra):
    """The study's loop (reference simulation, 0.3 s) with explicit compensation (the law includes g, the plant adds
    nothing) and with the FCI convention (``fci_gravity`` = 1 sets both: the plant adds g of its model, the law
    omits its own), the models agreeing."""
    from rnsfmu.families.spatial import study as spatial_study
    from rnsfmu.scenarios import load_scenario
    plain = load_scenario(name, stop_time=0.3)
    fci = load_scenario(name, stop_time=0.3, fci_gravity=1, **extra)
    assert fci.c[list(fci.controller_names).index("fci_gravity")] == 1.0
    return plain, spatial_study.simulate(plain, progress=False), spatial_study.simulate(fci, progress=False)


def _loop_difference(s, a, b):
    """max |a - b| / max(1, |a|) over the rows after t = 0 and the columns, the torque columns of b with the robot's
    compensation g(q_k) added (the torque the motors apply); the first row's base wrench is "under the torque of
    the last step", none at t = 0: the falling arm in one loop, the one the robot compensates at rest in the
    other. Returns (worst, its column)."""
    plant = TablePlant(arm_description(s.arm))
    g_fn = plant.functions()["fci_compensation"]
    qv = s.q.copy()
    qv[plant.names.index("fci_gravity")] = 1.0
    th = b.group("theta")
    g = np.array(g_fn.map(len(th))(th.T, np.tile(qv[:, None], (1, len(th))))).T
    bd = b.data.copy()
    for k in range(1, plant.n + 1):
        for col in (f"tau[{k}]", f"tau_cmd[{k}]"):
            bd[:, b.columns.index(col)] += g[:, k - 1]
    scale = np.maximum(1.0, np.abs(a.data).max(axis=0))
    err = (np.abs(a.data - bd) / scale)[1:]
    j = int(np.argmax(err.max(axis=0)))
    return float(err.max()), a.columns[j]


@pytest.mark.parametrize("name", ["panda-os", "panda-rns"])
def test_closed_loop_fci_mode_equals_explicit_compensation(name):
    """With the robot's compensation held over its 1 kHz loop (``fci_gravity.period`` = 1e-3 s, the default; its
    ticks are the law's samples), FCI mode equals explicit compensation to 1e-9 of every signal, the applied torque
    included (measured: 2e-11 of the normal force for panda-os, 3e-13 for panda-rns); the commands differ by the
    gravity torque."""
    s, a, b = _fci_runs(name)
    worst, col = _loop_difference(s, a, b)
    assert worst < 1e-9, (col, worst)
    ia = [a.columns.index(f"tau_cmd[{k}]") for k in range(1, 8)]
    assert np.abs(a.data[:, ia] - b.data[:, ia]).max() > 1.0          # the commands differ: by the gravity torque


def test_closed_loop_fci_mode_continuous_differs():
    """The control: ``fci_gravity.period`` = 0 (the plant's compensation g(q(t)) continuous, an ideal inner loop,
    against the law's g(q_k) held over its sample) is not explicit compensation: the loops differ by O(T |dg/dq qd|)
    (measured: theta_dot 6e-7 rad/s, TCP 1e-8 m, normal force 3e-7 N)."""
    s, a, b = _fci_runs("panda-os", **{"fci_gravity.period": 0.0})
    worst, _ = _loop_difference(s, a, b)
    assert 1e-8 < worst < 1e-4, worst
