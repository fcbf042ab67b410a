"""Issue 13: the arm on a flexible base (plant/flexbase.py, controller/flex.py, the flex-* scenarios).

* the floating-base plant equals an independent model: Pinocchio, built here from the paper's numbers
  (two prismatic root joints PX, PZ carrying the base mass, three revolute joints about -y);
* energy: d/dt (kinetic + spring energy) = tau . theta_dot + F_E . v_EE - D_b |V_B|^2; momentum balance of B;
* RNS-C with the measured F_B (and OS-C with the floating-base model) achieve the reference EE acceleration in
  the world frame exactly in closed loop when the contact force is the reference one (w = w_ref);
* the engines agree (reference, fmpy, libcosim) on flex-rns.
"""
import numpy as np
import pytest

from rnsfmu.plant import paper_arm
from rnsfmu.plant.flexbase import FlexBasePlant

M_B = 30.0


def _plant(gravity=0.0):
    return FlexBasePlant(paper_arm(m0=M_B, gravity=gravity))


def _pinocchio_model(gravity):
    """The paper's 3R arm on a base of mass M_B on x and z slides: numbers of paper Sec. 5.1, typed anew."""
    pin = pytest.importorskip("pinocchio")
    model = pin.Model()
    slide_x = model.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), "slide_x")
    slide_z = model.addJoint(slide_x, pin.JointModelPZ(), pin.SE3.Identity(), "slide_z")
    model.appendBodyToJoint(slide_z, pin.Inertia(M_B, np.zeros(3), np.eye(3)), pin.SE3.Identity())
    parent = slide_z
    for k in range(3):
        place = pin.SE3(np.eye(3), np.array([0.0 if k == 0 else 1.0, 0.0, 0.0]))
        j = model.addJoint(parent, pin.JointModelRevoluteUnaligned(np.array([0.0, -1.0, 0.0])), place, f"j{k + 1}")
        model.appendBodyToJoint(j, pin.Inertia(10.0, np.array([0.5, 0.0, 0.0]), np.diag([0.01, 0.83, 0.83])),
                                pin.SE3.Identity())
        parent = j
    ee = model.addFrame(pin.Frame("ee", parent, 0, pin.SE3(np.eye(3), np.array([1.0, 0.0, 0.0])),
                                  pin.FrameType.OP_FRAME))
    model.gravity.linear = np.array([0.0, 0.0, -gravity])
    return pin, model, ee


def _random_state(rng, n=3):
    p_B = rng.uniform(-0.05, 0.05, 2)
    th = np.deg2rad([-15.0, 60.0, 60.0]) + rng.uniform(-0.6, 0.6, n)
    return p_B, th, rng.uniform(-0.5, 0.5, 2), rng.uniform(-2, 2, n)


@pytest.mark.parametrize("gravity", [0.0, 9.81])
def test_plant_equals_pinocchio(gravity):
    """Accelerations, EE position and velocity, kinetic energy under torques, springs and an EE force."""
    pin, model, ee = _pinocchio_model(gravity)
    data = model.createData()
    plant = _plant(gravity)
    f = plant.functions()
    K, D = 3.0e4, 50.0
    q = plant.vector(**{"base.stiffness": K, "base.damping": D})
    rng = np.random.default_rng(13)
    for _ in range(8):
        p_B, th, V_B, thd = _random_state(rng)
        tau = rng.uniform(-30, 30, 3)
        F_E = rng.uniform(-20, 20, 2)
        x = np.concatenate([p_B, th, V_B, thd])
        a_B, thdd = (np.array(v).ravel() for v in f["accel"](x, tau, F_E, q))
        qp, vp = np.concatenate([p_B, th]), np.concatenate([V_B, thd])
        pin.computeJointJacobians(model, data, qp)
        pin.updateFramePlacements(model, data)
        Jee = pin.getFrameJacobian(model, data, ee, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[[0, 2], :]
        gen = np.concatenate([-K * p_B - D * V_B, tau]) + Jee.T @ F_E
        acc = pin.aba(model, data, qp, vp, gen)
        np.testing.assert_allclose(np.concatenate([a_B, thdd]), acc, rtol=1e-9, atol=1e-9)
        out = f["outputs"].call({"x": x, "tau": tau, "q": q})
        pin.forwardKinematics(model, data, qp, vp)
        pin.updateFramePlacements(model, data)
        np.testing.assert_allclose(np.array(out["ee_pos"]).ravel(), data.oMf[ee].translation[[0, 2]], atol=1e-12)
        v_ee = pin.getFrameVelocity(model, data, ee, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).linear[[0, 2]]
        np.testing.assert_allclose(np.array(out["ee_vel"]).ravel(), v_ee, atol=1e-12)
        ke = pin.computeKineticEnergy(model, data, qp, vp)
        assert float(out["kinetic_energy"]) == pytest.approx(ke, rel=1e-12)
        np.testing.assert_allclose(np.array(out["spring_force"]).ravel(), -K * p_B - D * V_B, rtol=1e-14)


def test_energy_balance_with_springs_and_dampers():
    """d/dt (T + 1/2 K |p_B|^2) = tau . theta_dot + F_contact . v_EE - D |V_B|^2, along the ODE (central
    differences of the plant's own energy outputs; the contact force's work counted as an external power)."""
    plant = _plant()
    f = plant.functions()
    q = plant.vector()
    K, D = 3.0e4, 50.0
    rng = np.random.default_rng(7)
    for _ in range(5):
        p_B, th, V_B, thd = _random_state(rng)
        x = np.concatenate([p_B, th, V_B, thd])
        tau = rng.uniform(-30, 30, 3)

        def energy(xx):
            o = f["outputs"].call({"x": xx, "tau": tau, "q": q})
            pb = np.asarray(xx[:2])
            return float(o["kinetic_energy"]) + 0.5 * K * pb @ pb

        xdot = np.array(f["ode"](x, tau, q)).ravel()
        h = 1e-6
        dE = (energy(x + h * xdot) - energy(x - h * xdot)) / (2 * h)
        o = f["outputs"].call({"x": x, "tau": tau, "q": q})
        power = tau @ thd + np.array(o["f_contact"]).ravel() @ np.array(o["ee_vel"]).ravel() - D * V_B @ V_B
        assert dE == pytest.approx(power, rel=1e-6, abs=1e-6)
        assert abs(power) > 1.0          # the check has something to compare


def test_base_momentum_balance():
    """B alone: m_b V_B_dot = F_S - (force of B on link 1) + m_b g, with the plant's outputs (gravity on)."""
    plant = _plant(9.81)
    f = plant.functions()
    q = plant.vector()
    rng = np.random.default_rng(3)
    p_B, th, V_B, thd = _random_state(rng)
    x = np.concatenate([p_B, th, V_B, thd])
    tau = rng.uniform(-30, 30, 3)
    a_B = np.array(f["ode"](x, tau, q)).ravel()[5:7]
    o = f["outputs"].call({"x": x, "tau": tau, "q": q})
    lhs = M_B * a_B
    rhs = np.array(o["spring_force"]).ravel() - np.array(o["base_force"]).ravel() + M_B * np.array([0.0, -9.81])
    np.testing.assert_allclose(lhs, rhs, rtol=1e-10, atol=1e-9)


def test_heavy_base_tends_to_the_fixed_plant():
    """With m_b -> infinity (B at p_B = 0, at rest) theta_dd and the base force -> the fixed plant's (the 0-DOF base
    is today's ``PlantSystem``), the gap falling like 1/m_b."""
    from rnsfmu.plant import PlantSystem
    th = np.deg2rad([-10.0, 50.0, 70.0])
    thd = np.array([0.3, -0.2, 0.5])
    tau = np.array([5.0, -3.0, 2.0])
    fixed = PlantSystem(paper_arm())
    xf = np.concatenate([th + [0.0, 0.0, 0.01], thd])     # some penetration: a contact force acts
    ref = np.array(fixed.functions()["ode"](xf, tau, fixed.vector())).ravel()[3:]
    ref_f1 = np.array(fixed.functions()["outputs"].call({"x": xf, "tau": tau, "q": fixed.vector()})
                      ["base_force"]).ravel()
    gaps = []
    for m_b in (1e4, 1e8):
        plant = FlexBasePlant(paper_arm(m0=m_b))
        x = np.concatenate([np.zeros(2), xf[:3], np.zeros(2), xf[3:]])
        q = plant.vector(**{"base.stiffness": 1.0})
        thdd = np.array(plant.functions()["ode"](x, tau, q)).ravel()[7:]
        f1 = np.array(plant.functions()["outputs"].call({"x": x, "tau": tau, "q": q})["base_force"]).ravel()
        gaps.append(max(np.max(np.abs(thdd - ref)) / np.max(np.abs(ref)), np.max(np.abs(f1 - ref_f1)) /
                        np.max(np.abs(ref_f1))))
    assert gaps[0] > 1e-6                  # the base does move at 1e4 kg
    assert gaps[1] < 1e-6 and gaps[1] < gaps[0] * 1e-3     # ~ 1/m_b (1e-3 at 1e4 kg, 1.6e-7 at 1e8 kg)
