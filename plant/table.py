"""A spatial arm whose tool centre point touches a plane (a table or a wall): the spatial plant.

The plane passes through the point ``surface.point`` with the unit normal ``surface.normal``
pointing out of the material (+z for a table seen from above; any direction, normalised here).
With p the TCP position and v its velocity:

* penetration delta = n . (p0 - p), its rate delta_dot = -n . v;
* normal force f = K delta + D delta_dot (bilateral), or max(0, f) (``surface.unilateral`` = 1);
* tangential friction (``friction.on`` = 1): with v_t = v - (n . v) n,
  f_t = -(mu f tanh(|v_t| / v_eps) + b |v_t|) v_t / |v_t|, written as
  -(mu f tanh(s / v_eps) / s + b) v_t with s = sqrt(|v_t|^2 + s_min^2), s_min = 1e-12 m/s (smooth at v_t = 0);
* the wrench on the TCP [f n + f_t; 0] (a point contact: no moment about the TCP).

The arm as a real one (``realism_parameters``; every option off by default, the plant then computes exactly what
it computed without them):

* FCI gravity (``fci_gravity`` = 1): the robot adds its own gravity compensation g(q) (of the plant's arm, the
  payload too when ``fci_gravity.payload`` = 1) to the commanded torque, as a Franka's torque interface does,
  computed at the ticks of the robot's own loop (``fci_gravity.period``, 1 ms) from the q of that instant and
  held until the next (``TablePlant._robot_loop_functions``; period 0: g(q(t)) continuous, inside ``ode``);
* torque saturation (``torque_saturation.on`` = 1): the motor torque tau_m = tau + g_FCI is clipped to the URDF
  efforts; output ``tau_motor[k]`` and the flag ``torque_saturated`` (some |tau_m| above its effort, clipped or not);
* joint friction (``joint_friction.on`` = 1), Gaz et al. (IEEE RA-L 2019) per joint,
  tau_f = phi1 / (1 + exp(-phi2 (qd + phi3))) - phi1 / (1 + exp(-phi2 phi3)) + viscous qd, subtracted from
  the motor torque (output ``tau_friction[k]``);
* joint stops (``joint_stop.on`` = 1) at the URDF limits: unilateral spring-dampers
  tau_s = -max(0, K (q - upper) + D qd) above the range, max(0, K (lower - q) - D qd) below it (the damper
  only pushes), outputs ``joint_stop_active[k]`` and ``limit_contact`` (how many joints are at a stop);
  ``velocity_limit`` flags some |qd| above its URDF velocity;
* a payload at the TCP: ``payload.mass``, its CoM ``payload.com_*`` and inertia ``payload.i**`` about the CoM in
  the TCP frame, added to the last link's rigid-body inertia (zero: nothing added).

So the joint torque is tau_j = sat(tau + g_FCI) - tau_f(qd) + tau_s(q, qd), g_FCI held or continuous.

The plant is the fixed-base arm under that wrench and gravity: M(q) qdd + c + g = tau_j + J6^T w, solved by
the articulated-body algorithm of ``plant.recursive.RecursiveArm`` (``dynamics="expanded"``: by the expanded
matrices of ``ArmModel``, the slower independent form the tests compare with). Its parameters: the arm's (``ParameterLayout``) then the environment's
(``table_parameters``), one flat vector ``q`` as for the planar plant.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from .algebra import body_inertia, cross3, dot3, dot6, inertia_add, inertia_times, sym3
from .description import ArmDescription, DescriptionError
from .dynamics import ArmModel
from .graph import split_invariant
from .parameters import POSITIVE_STIFFNESS, Parameter, ParameterLayout
from .recursive import RecursiveArm
from .system import ArmPlant, rk4_step

S_MIN = 1e-12        # m/s, regularises |v_t| at rest
# The options of the real arm that cost work when on; all off (friction.on exactly 0, the others <= 0.5), ``rk4``
# runs the ideal arm's dynamics, built with them as constants 0 (TablePlant._rk4).
SWITCHES = ("friction.on", "fci_gravity", "torque_saturation.on", "joint_friction.on", "joint_stop.on")


def table_parameters(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), stiffness=5.0e4, damping=5.0e2,
                     unilateral=False, friction=False, mu=0.3, v_eps=1e-3, viscous=0.0) -> list[Parameter]:
    """The environment parameters of the plane (a table through ``point`` with normal ``normal``)."""
    n = np.asarray(normal, dtype=float)
    if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) < 1e-9:
        raise DescriptionError(f"surface normal must be a finite non-zero 3-vector, got {normal!r}")
    n = n / np.linalg.norm(n)
    out = [Parameter(f"surface.point_{a}", float(point[i]), "m", f"a point of the contact plane, world {a}")
           for i, a in enumerate("xyz")]
    out += [Parameter(f"surface.normal_{a}", float(n[i]), "1", f"normal of the plane out of the material, world {a} "
                      f"(normalised by the model)", min=-1.0, max=1.0) for i, a in enumerate("xyz")]
    out += [
        Parameter("surface.stiffness", stiffness, "N/m", "contact spring constant K along the normal",
                  min=POSITIVE_STIFFNESS),
        Parameter("surface.damping", damping, "N.s/m", "contact damper constant D along the normal", min=0.0),
        Parameter("surface.unilateral", float(unilateral), "", "1: unilateral contact f = max(0, K d + D d'), "
                                                                "0: bilateral", "Boolean"),
        Parameter("friction.on", float(friction), "", "1: viscous-Coulomb tangential friction at the contact",
                  "Boolean"),
        Parameter("friction.mu", mu, "1", "Coulomb friction coefficient", min=0.0),
        Parameter("friction.v_eps", v_eps, "m/s", "tangential speed at which Coulomb friction is tanh(1) of mu f",
                  min=1e-9),
        Parameter("friction.viscous", viscous, "N.s/m", "viscous friction coefficient b", min=0.0),
    ]
    return out


# Gaz, Cognetti, Oliva, Robuffo Giordano, De Luca, IEEE RA-L 4(4) 2019, supplementary Table I: the Panda's joints
PANDA_FRICTION = {
    "phi1": (0.54615, 0.87224, 0.64068, 1.2794, 0.83904, 0.30301, 0.56489),              # N m
    "phi2": (5.1181, 9.0657, 10.136, 5.5903, 8.3469, 17.133, 10.336),                    # s/rad
    "phi3": (0.039533, 0.025882, -0.046070, 0.036194, 0.026226, -0.021047, 0.0035526),  # rad/s
}
JOINT_STOP_STIFFNESS = 1.0e5      # N m/rad: 87 N m (the Panda's largest effort) pushes 0.87 mrad into a stop
JOINT_STOP_DAMPING = 50.0         # N m s/rad: critical for the Panda's joint 7 (0.0067 kg m2), 0.06 of it for joint 2
PAYLOAD_INERTIA = ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")
FCI_PERIOD = 1.0e-3               # s: a Franka's control loop runs at 1 kHz


def friction_defaults(desc: ArmDescription) -> dict[str, tuple]:
    """The joint-friction parameters' defaults: the Panda's identified values, zero for other arms."""
    if desc.name == "panda" and desc.n == 7:
        return dict(PANDA_FRICTION)
    return {k: (0.0,) * desc.n for k in PANDA_FRICTION}


def realism_parameters(desc: ArmDescription) -> list[Parameter]:
    """The options that make the plant a real arm (module docstring); every one off or zero by default."""
    n, fr = desc.n, friction_defaults(desc)
    out = [Parameter("fci_gravity", 0.0, "", "1: the robot adds its own gravity compensation g(q) to the commanded "
                     "torque (FCI torque interface; the controller omits its gravity term)", "Boolean"),
           Parameter("fci_gravity.payload", 0.0, "", "1: the FCI gravity compensation includes the payload (the load "
                     "is configured on the robot), 0: the arm's only", "Boolean"),
           Parameter("fci_gravity.period", FCI_PERIOD, "s", "period of the robot's own control loop: the FCI "
                     "compensation g(q) is computed at its ticks from the q of that instant and held until the next "
                     "(0: continuous g(q(t)), an ideal inner loop)", min=0.0, max=1.0),
           Parameter("torque_saturation.on", 0.0, "", "1: clip the motor torque tau + g_FCI to the URDF efforts",
                     "Boolean"),
           Parameter("joint_friction.on", 0.0, "", "1: joint friction (Gaz et al. 2019 + viscous) acts", "Boolean")]
    for key, unit, text, lo in (("phi1", "N.m", "amplitude phi1 of the friction sigmoid", 0.0),
                                ("phi2", "s/rad", "slope phi2 of the friction sigmoid", 0.0),
                                ("phi3", "rad/s", "velocity offset phi3 of the friction sigmoid", None)):
        out += [Parameter(f"joint_friction.{key}[{k}]", float(fr[key][k - 1]), unit, f"{text}, joint {k}", min=lo)
                for k in range(1, n + 1)]
    out += [Parameter(f"joint_friction.viscous[{k}]", 0.0, "N.m.s/rad", f"viscous joint friction, joint {k}",
                      min=0.0) for k in range(1, n + 1)]
    out += [Parameter("joint_stop.on", 0.0, "", "1: unilateral spring-damper stops at the URDF joint limits",
                      "Boolean"),
            Parameter("joint_stop.stiffness", JOINT_STOP_STIFFNESS, "N.m/rad", "stiffness K of the joint stops "
                      "(1e5: |lambda| h = 0.39 at the 0.1 ms substep on the Panda; RK4 is stable to |lambda| h ~ 2.8)", min=0.0),
            Parameter("joint_stop.damping", JOINT_STOP_DAMPING, "N.m.s/rad", "damping D of the joint stops", min=0.0)]
    out += [Parameter("payload.mass", 0.0, "kg", "mass of a payload fixed at the TCP (0: none)", min=0.0)]
    out += [Parameter(f"payload.com_{a}", 0.0, "m", f"centre of mass of the payload, {a} in the TCP frame")
            for a in "xyz"]
    out += [Parameter(f"payload.{k}", 0.0, "kg.m2", f"inertia of the payload about its CoM (TCP axes), {k}",
                      min=0.0 if k in ("ixx", "iyy", "izz") else None) for k in PAYLOAD_INERTIA]
    return out


def joint_friction(qd, phi1, phi2, phi3, viscous):
    """Gaz et al. (2019) joint friction plus viscous, elementwise (CasADi or numpy): the torque friction takes."""
    return phi1 / (1 + ca.exp(-phi2 * (qd + phi3))) - phi1 / (1 + ca.exp(-phi2 * phi3)) + viscous * qd


def joint_stop_torque(q, qd, lower, upper, K, D):
    """The torque of unilateral spring-damper stops at [lower, upper] on one joint (CasADi scalars)."""
    out = 0
    if math.isfinite(upper):
        out = out - ca.if_else(q > upper, ca.fmax(0, K * (q - upper) + D * qd), 0)
    if math.isfinite(lower):
        out = out + ca.if_else(q < lower, ca.fmax(0, K * (lower - q) - D * qd), 0)
    return out


def payload_arm_parameters(desc: ArmDescription, p_arm, payload) -> np.ndarray:
    """The arm parameter vector (numbers) with a payload merged into the last link (mass, CoM, inertia combined):
    the model of an arm that knows its payload. ``payload``: {"mass", "com" (3, TCP frame), "inertia" (3x3 about
    the CoM, TCP axes)}."""
    lay = ParameterLayout(desc)
    p = np.array(p_arm, dtype=float)
    mp = float(payload.get("mass", 0.0))
    if mp <= 0:
        return p
    n = desc.n
    get = lambda k: p[lay.index[k]]                                                 # noqa: E731
    m = get(f"link{n}.mass")
    c = np.array([get(f"link{n}.com_{a}") for a in "xyz"])
    ii = {k: get(f"link{n}.{k}") for k in PAYLOAD_INERTIA}
    I = np.array([[ii["ixx"], ii["ixy"], ii["ixz"]], [ii["ixy"], ii["iyy"], ii["iyz"]],
                  [ii["ixz"], ii["iyz"], ii["izz"]]])
    ee = np.array([get(f"ee.offset_{a}") for a in "xyz"])
    Ree = np.asarray(desc.ee_rot, dtype=float)
    cp = ee + Ree @ np.asarray(payload.get("com", np.zeros(3)), dtype=float)
    Ip = Ree @ np.asarray(payload.get("inertia", np.zeros((3, 3))), dtype=float) @ Ree.T
    mt = m + mp
    ct = (m * c + mp * cp) / mt
    shift = lambda r: (r @ r) * np.eye(3) - np.outer(r, r)                          # noqa: E731
    It = I + m * shift(c - ct) + Ip + mp * shift(cp - ct)
    p[lay.index[f"link{n}.mass"]] = mt
    for i, a in enumerate("xyz"):
        p[lay.index[f"link{n}.com_{a}"]] = ct[i]
    for k, (i, j) in zip(PAYLOAD_INERTIA, ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
        p[lay.index[f"link{n}.{k}"]] = It[i, j]
    return p


def plane_contact(pos, vel, env):
    """Normal force f, the wrench on the TCP, penetration and the unit normal, for the environment ``env``."""
    p0 = ca.vertcat(env["surface.point_x"], env["surface.point_y"], env["surface.point_z"])
    nn = ca.vertcat(env["surface.normal_x"], env["surface.normal_y"], env["surface.normal_z"])
    n = nn / ca.norm_2(nn)
    delta = ca.dot(n, p0 - pos)
    delta_dot = -ca.dot(n, vel)
    f_lin = env["surface.stiffness"] * delta + env["surface.damping"] * delta_dot
    f = ca.if_else(env["surface.unilateral"] > 0.5, ca.fmax(0, f_lin), f_lin)
    v_t = vel - ca.dot(n, vel) * n
    s = ca.sqrt(ca.dot(v_t, v_t) + S_MIN ** 2)
    f_t = -(env["friction.mu"] * f * ca.tanh(s / env["friction.v_eps"]) / s + env["friction.viscous"]) * v_t
    force = f * n + env["friction.on"] * f_t
    return {"f": f, "force": force, "wrench": ca.vertcat(force, ca.SX.zeros(3)), "delta": delta,
            "delta_dot": delta_dot, "n": n}


class TablePlant(ArmPlant):
    """The spatial arm with its TCP in contact with a plane; ``params`` lists arm, environment, then the realism
    options (``realism_parameters``)."""

    OUTPUTS = ["theta", "theta_dot", "ee_pos", "ee_vel", "f_normal", "f_contact", "base_wrench", "kinetic_energy",
               "penetration", "tau_motor", "tau_friction", "joint_stop_active", "limit_contact", "torque_saturated",
               "velocity_limit"]

    def __init__(self, desc: ArmDescription, dynamics: str = "recursive", **environment):
        if dynamics not in ("recursive", "expanded"):
            raise DescriptionError(f"dynamics must be 'recursive' or 'expanded', got {dynamics!r}")
        self.desc, self.dynamics = desc, dynamics
        self.arm = ArmModel(desc)
        self.rec = RecursiveArm(desc)
        self.n = desc.n
        if "point" not in environment:             # default: the plane through the TCP at q0
            q0 = desc.q0 if desc.q0 is not None else np.zeros(desc.n)
            ee = self.arm.functions()["ee"](q0, self.arm.layout.values)
            environment["point"] = np.array(ee[0]).ravel()
        self._set_parameters(table_parameters(**environment) + realism_parameters(desc))

    def _env(self, q):
        na = self.arm.np
        return {p.name: q[na + i] for i, p in enumerate(self.env_params)}

    def _jvec(self, env, name):
        return ca.vertcat(*[env[f"{name}[{k}]"] for k in range(1, self.n + 1)])

    def _payload(self, env):
        """The payload's rigid-body inertia (m, h, Ib) about link n's origin in link n's axes (zero when none)."""
        Ree = ca.DM(self.rec.ee_rot)
        mp = env["payload.mass"]
        c_tcp = ca.vertcat(*[env[f"payload.com_{a}"] for a in "xyz"])
        ii = {k: env[f"payload.{k}"] for k in PAYLOAD_INERTIA}
        I_tcp = sym3([[ii["ixx"], ii["ixy"], ii["ixz"]], [0, ii["iyy"], ii["iyz"]], [0, 0, ii["izz"]]])
        return mp, c_tcp, Ree, I_tcp

    def _payload_body(self, env, par):
        mp, c_tcp, Ree, I_tcp = self._payload(env)
        return body_inertia(mp, par["ee"] + Ree @ c_tcp, Ree @ I_tcp @ Ree.T)

    def _gravity(self, pose, par):
        """g(q) of M qdd + c + g = tau: z_k . ((H_k - M_k o_k) x (-g)), with M_k, H_k the mass and first moment
        (world) of links k..n."""
        n, gv = self.n, par["gravity"]
        out = [None] * n
        M, H = 0, ca.DM.zeros(3)
        for k in reversed(range(n)):
            M = M + par["mass"][k]
            H = H + par["mass"][k] * pose.o[k] + pose.R[k] @ par["I"][k][1]
            out[k] = -dot3(pose.z[k], cross3(H - M * pose.o[k], gv))
        return ca.vertcat(*out)

    def _payload_gravity(self, pose, par, body):
        """The payload's part of g(q) (``body``: its (m, h, Ib) about link n's origin, link n's axes)."""
        m, h = body[0], body[1]
        H = m * pose.o[-1] + pose.R[-1] @ h
        return ca.vertcat(*[-dot3(pose.z[k], cross3(H - m * pose.o[k], par["gravity"])) for k in range(self.n)])

    def _fci_torque(self, env, pose, par, payload):
        """g_FCI(q): the robot's own gravity compensation (with the payload's part when ``fci_gravity.payload``),
        zero when ``fci_gravity`` = 0."""
        n = self.n
        g = self._gravity(pose, par) + ca.if_else(env["fci_gravity.payload"] > 0.5,
                                                  self._payload_gravity(pose, par, payload), ca.DM.zeros(n))
        return ca.if_else(env["fci_gravity"] > 0.5, g, ca.DM.zeros(n))

    def fci_compensation(self, theta, q):
        """g_FCI at the joint angles ``theta`` (symbolic): what the robot's loop computes at a tick."""
        env = self._env(q)
        par = self.rec.unpack(q[:self.arm.np])
        return self._fci_torque(env, self.rec.pose(theta, par), par, self._payload_body(env, par))

    def joint_torque(self, theta, theta_dot, tau, env, pose=None, par=None, payload=None):
        """(tau_j, tau_motor, tau_friction, stop torque, motor demand tau + g_FCI before saturation): what acts
        on the joints under the command ``tau``."""
        n = self.n
        tau_m = tau
        if pose is not None:
            tau_m = tau + self._fci_torque(env, pose, par, payload)
        eff = [j.effort for j in self.desc.joints]
        clipped = ca.vertcat(*[ca.fmin(ca.fmax(tau_m[k], -eff[k]), eff[k]) if math.isfinite(eff[k]) else tau_m[k]
                               for k in range(n)])
        demand = tau_m
        tau_m = ca.if_else(env["torque_saturation.on"] > 0.5, clipped, tau_m)
        tf = joint_friction(theta_dot, self._jvec(env, "joint_friction.phi1"), self._jvec(env, "joint_friction.phi2"),
                            self._jvec(env, "joint_friction.phi3"), self._jvec(env, "joint_friction.viscous"))
        tf = ca.if_else(env["joint_friction.on"] > 0.5, tf, ca.DM.zeros(n))
        K, D = env["joint_stop.stiffness"], env["joint_stop.damping"]
        ts = ca.vertcat(*[joint_stop_torque(theta[k], theta_dot[k], j.lower, j.upper, K, D)
                          for k, j in enumerate(self.desc.joints)])
        ts = ca.if_else(env["joint_stop.on"] > 0.5, ts, ca.DM.zeros(n))
        return tau_m - tf + ts, tau_m, tf, ts, demand

    def _terms(self, theta, theta_dot, tau, q):
        """Contact, TCP position and velocity, qdd, base wrench, kinetic energy and the joint torques (tau_j,
        tau_motor, tau_friction) at (theta, theta_dot, tau)."""
        p = q[:self.arm.np]
        env = self._env(q)
        if self.dynamics == "expanded":
            arm = self.arm
            pe = self._merged(p, env)
            kin = arm.kinematics(theta, pe)
            vel = kin.J6[0:3, :] @ theta_dot
            c = plane_contact(kin.p_ee, vel, env)
            rp = self.rec.unpack(p)
            pose = self.rec.pose(theta, rp)
            tj = self.joint_torque(theta, theta_dot, tau, env, pose, rp, self._payload_body(env, rp))
            qdd = arm.forward_dynamics(theta, theta_dot, tj[0], pe, c["wrench"], kin)
            base = lambda: arm.rnea(theta, theta_dot, qdd, pe, c["wrench"])[1]              # noqa: E731
            ke = lambda: arm.kinetic_energy(theta, theta_dot, pe, kin)                      # noqa: E731
            return c, kin.p_ee, vel, qdd, base, ke, tj
        rec = self.rec
        par = rec.unpack(p)
        pose = rec.pose(theta, par)
        pay = self._payload_body(env, par)
        tj = self.joint_torque(theta, theta_dot, tau, env, pose, par, pay)
        par = dict(par)
        par["I"] = list(par["I"][:-1]) + [inertia_add(par["I"][-1], pay)]
        V, _ = rec.velocities(theta, theta_dot, pose)
        v, w = V[-1]
        vel = pose.R[-1] @ (v + cross3(w, par["ee"]))
        c = plane_contact(pose.p_ee, vel, env)
        qdd = rec.aba(theta, theta_dot, tj[0], par, pose, c["wrench"])
        base = lambda: rec.rnea_pass(theta, theta_dot, qdd, par, pose, wrench_ee=c["wrench"])[1]  # noqa: E731
        ke = lambda: sum(0.5 * dot6(V[k], inertia_times(par["I"][k], V[k])) for k in range(self.n))  # noqa: E731
        return c, pose.p_ee, vel, qdd, base, ke, tj

    def _merged(self, p, env):
        """The arm parameters with the payload merged into link n (symbolic; for the expanded dynamics)."""
        lay, n = self.arm.layout, self.n
        mp, c_tcp, Ree, I_tcp = self._payload(env)
        get = lambda k: p[lay.index[k]]                                              # noqa: E731
        m = get(f"link{n}.mass")
        c = ca.vertcat(*[get(f"link{n}.com_{a}") for a in "xyz"])
        ii = {k: get(f"link{n}.{k}") for k in PAYLOAD_INERTIA}
        I = sym3([[ii["ixx"], ii["ixy"], ii["ixz"]], [0, ii["iyy"], ii["iyz"]], [0, 0, ii["izz"]]])
        ee = ca.vertcat(*[get(f"ee.offset_{a}") for a in "xyz"])
        cp = ee + Ree @ c_tcp
        mt = m + mp
        ct = (m * c + mp * cp) / mt
        shift = lambda r: ca.dot(r, r) * ca.SX.eye(3) - r @ r.T                      # noqa: E731
        It = I + m * shift(c - ct) + Ree @ I_tcp @ Ree.T + mp * shift(cp - ct)
        out = [p[i] for i in range(p.shape[0])]
        out[lay.index[f"link{n}.mass"]] = mt
        for i, a in enumerate("xyz"):
            out[lay.index[f"link{n}.com_{a}"]] = ct[i]
        for k, (i, j) in zip(PAYLOAD_INERTIA, ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))):
            out[lay.index[f"link{n}.{k}"]] = It[i, j]
        return ca.vertcat(*out)

    def ode(self, x, tau, q):
        n = self.n
        qdd = self._terms(x[:n], x[n:], tau, q)[3]
        return ca.vertcat(x[n:], qdd)

    def step_function(self, h: float, substeps: int) -> ca.Function:
        """One macro step of ``substeps`` RK4 steps of ``h`` (tau held): (x, tau, q) -> x_next, an MX graph
        that calls the compact ``rk4`` Function (what the FMU's doStep does with the FCI compensation off or
        continuous: the held one is ``substep``'s; for the benchmark)."""
        rk4 = self.functions()["rk4"]
        n = self.n
        x, tau, q = ca.MX.sym("x", 2 * n), ca.MX.sym("tau", n), ca.MX.sym("q", self.nq)
        xn = x
        for _ in range(int(substeps)):
            xn = rk4(xn, tau, q, h)
        return ca.Function("table_plant_step", [x, tau, q], [xn], ["x", "tau", "q"], ["x_next"])

    def functions(self) -> dict[str, ca.Function]:
        """``ode``, ``rk4`` (one classical RK4 step of length h) and ``outputs`` (``OUTPUTS``)."""
        if self._functions is not None:
            return self._functions
        n = self.n
        x, tau = ca.SX.sym("x", 2 * n), ca.SX.sym("tau", n)
        q = ca.SX.sym("q", self.nq)
        ode = ca.Function("table_plant_ode", [x, tau, q], [self.ode(x, tau, q)], ["x", "tau", "q"], ["x_dot"],
                          {"cse": True})
        rk4 = self._rk4(ode)
        theta, theta_dot = x[:n], x[n:]
        c, pos, vel, _, base, ke, (_, tau_m, tau_f, tau_s, demand) = self._terms(theta, theta_dot, tau, q)
        stop = ca.vertcat(*[ca.fabs(tau_s[k]) > 0 for k in range(n)])
        eff = [j.effort for j in self.desc.joints]
        over = sum(ca.fabs(demand[k]) > eff[k] for k in range(n) if math.isfinite(eff[k]))
        vlim = [j.velocity for j in self.desc.joints]
        fast = sum(ca.fabs(theta_dot[k]) > vlim[k] for k in range(n) if math.isfinite(vlim[k]))
        outputs = ca.Function(
            "table_plant_outputs", [x, tau, q],
            [theta, theta_dot, pos, vel, c["f"], c["force"], base(), ke(), c["delta"], tau_m, tau_f, stop,
             ca.sum1(stop), ca.SX(over) > 0, ca.SX(fast) > 0], ["x", "tau", "q"], self.OUTPUTS, {"cse": True})
        self._functions = {"ode": ode, "rk4": rk4, "outputs": outputs}
        self._functions.update(self._robot_loop_functions(q, rk4, outputs))
        return self._functions

    def _rk4(self, ode: ca.Function) -> ca.Function:
        """One classical RK4 step of ``ode`` (x, tau, q, h) -> x_next, as an MX graph calling compact SX pieces (the
        generated C keeps one copy of the dynamics: about 2x faster than four copies inlined into one SX function,
        measured), in the form that costs least (issue 21) and computes the same numbers:

        * with every option of ``SWITCHES`` off, the dynamics of the ideal arm: ``ode`` built with them as constants
          0, so friction, joint stops, the FCI compensation and the saturation cost nothing (a conditional call:
          an ``if`` in the generated C); the same operations on the same values where they are on, since an
          ``if_else`` on an option that is off added 0 (up to the sign of a zero);
        * the operations that depend on the parameters alone (the links' spatial inertias, the payload merged into
          the last link, the unit normal) done once per step, not at each of the four stages
          (``graph.split_invariant``).

        The expanded dynamics (``dynamics="expanded"``, the first version the bench and the tests compare with)
        keep the plain RK4 of ``ode``."""
        n, nq = self.n, self.nq
        X, T, Q, H = ca.MX.sym("x", 2 * n), ca.MX.sym("tau", n), ca.MX.sym("q", nq), ca.MX.sym("h")
        if self.dynamics == "expanded":
            return ca.Function("table_plant_rk4", [X, T, Q, H], [rk4_step(ode, X, T, Q, H)], ["x", "tau", "q", "h"],
                               ["x_next"])
        x, tau, q = ca.SX.sym("x", 2 * n), ca.SX.sym("tau", n), ca.SX.sym("q", nq)
        idx = [self.names.index(s) for s in SWITCHES]
        q_ideal = ca.vertcat(*[ca.SX(0) if i in idx else q[i] for i in range(nq)])
        ideal = ca.Function("table_plant_ode_ideal", [x, tau, q], [ode(x, tau, q_ideal)], ["x", "tau", "q"],
                            ["x_dot"], {"cse": True})
        steps = []
        for g in (ode, ideal):
            pre, main = split_invariant(g, ["q"])
            D = pre(Q)
            steps.append(ca.Function(f"{g.name()}_rk4", [X, T, Q, H],
                                     [rk4_step(lambda x_, u_, q_: main(x_, u_, q_, D), X, T, Q, H)],
                                     ["x", "tau", "q", "h"], ["x_next"]))
        off = Q[idx[0]] == 0
        for i in idx[1:]:
            off = ca.logic_and(off, Q[i] <= 0.5)
        switch = ca.Function.conditional("table_plant_rk4_options", [steps[0]], steps[1])
        return ca.Function("table_plant_rk4", [X, T, Q, H], switch.call([off, X, T, Q, H]), ["x", "tau", "q", "h"],
                           ["x_next"])

    # ----------------------------------------------------------------------------------- the robot's own loop
    @property
    def n_loop(self) -> int:
        """Size of the robot loop's state r = [g_held (n); t_next; sampled] (``_robot_loop_functions``)."""
        return self.n + 2

    def _robot_loop_functions(self, q, rk4, outputs) -> dict[str, ca.Function]:
        """The FCI compensation held at the ticks of the robot's own loop (``fci_gravity.period`` > 0).

        r = [g_held (n); t_next; sampled]: the compensation computed at the last tick, the time of the next tick
        and 1 once a tick happened (0 after ``loop_init``). The held mode is on when ``fci_gravity`` = 1,
        ``fci_gravity.period`` > 0 and sampled = 1; then the arm moves under tau + g_held, the continuous
        g(q(t)) of ``ode`` switched off (the parameter vector passed on with ``fci_gravity`` = 0); otherwise
        tau and q pass through unchanged (``ode``, ``rk4``, ``outputs`` as they are: with ``fci_gravity`` = 0 or
        the period 0 these functions compute what ``rk4``/``outputs`` compute, bit for bit).

        * ``fci_compensation(theta, q) -> g``: g_FCI (zero when ``fci_gravity`` = 0);
        * ``loop_init(theta, q) -> r``: [g_FCI(theta); 0; 0] (the robot compensates the arm at rest before the
          start; the first substep is a tick);
        * ``loop_tick(r, theta, q, t, h) -> r``: at the start t of a substep of length h, a tick when none
          happened yet or t >= t_next - h/2 (the substep that starts nearest the tick): g_held = g_FCI(theta),
          t_next advanced by whole periods past t + h/2 (first tick: t + period), sampled = 1;
        * ``substep(xr, tau, q, t, h) -> xr``: xr = [theta; theta_dot; r]: the tick, then one RK4 step of h under
          the command tau with the held compensation (the FMU's doStep substep, the reference simulation's);
        * ``loop_outputs(xr, tau, q)``: ``outputs`` under the same torque (tau_motor = tau + g_held, the base
          wrench under it) and the same names.
        """
        n, nr = self.n, self.n_loop
        i_fci = self.names.index("fci_gravity")
        env = self._env(q)
        theta = ca.SX.sym("theta", n)
        g = self.fci_compensation(theta, q)
        comp = ca.Function("table_plant_fci_compensation", [theta, q], [g], ["theta", "q"], ["g"], {"cse": True})
        init = ca.Function("table_plant_loop_init", [theta, q], [ca.vertcat(g, 0, 0)], ["theta", "q"], ["r"],
                           {"cse": True})
        r, t, h, tau = ca.SX.sym("r", nr), ca.SX.sym("t"), ca.SX.sym("h"), ca.SX.sym("tau", n)
        period = env["fci_gravity.period"]
        active = ca.logic_and(env["fci_gravity"] > 0.5, period > 0)
        t_next, sampled = r[n], r[n + 1]
        due = ca.logic_or(sampled < 0.5, t >= t_next - h / 2)
        T = ca.if_else(period > 0, period, 1.0)
        later = t_next + (ca.floor((t + h / 2 - t_next) / T) + 1) * T
        ticked = ca.vertcat(g, ca.if_else(sampled > 0.5, later, t + T), 1)
        ticking = ca.Function("table_plant_loop_tick_on", [r, theta, q, t, h],
                              [ca.if_else(ca.logic_and(active, due), ticked, r)], ["r", "theta", "q", "t", "h"],
                              ["r_next"], {"cse": True})
        # with the robot loop off (no FCI compensation or period 0) r passes unchanged: g_FCI (the pose, 14 sin/cos)
        # is not computed at every substep (a conditional call; the same r: if_else added the unselected side's 0)
        R_, Th, Qm, Tt, Hh = (ca.MX.sym(k, v.sparsity()) for k, v in zip("r theta q t h".split(), (r, theta, q, t, h)))
        passing = ca.Function("table_plant_loop_tick_off", [R_, Th, Qm, Tt, Hh], [R_], ["r", "theta", "q", "t", "h"],
                              ["r_next"])
        on = ca.logic_and(Qm[i_fci] > 0.5, Qm[self.names.index("fci_gravity.period")] > 0)
        tick = ca.Function("table_plant_loop_tick", [R_, Th, Qm, Tt, Hh],
                           ca.Function.conditional("table_plant_loop_tick_switch", [passing], ticking).call(
                               [on, R_, Th, Qm, Tt, Hh]), ["r", "theta", "q", "t", "h"], ["r_next"])
        held = ca.logic_and(active, sampled > 0.5)
        q_held = ca.vertcat(q[:i_fci], ca.if_else(held, 0.0, q[i_fci]), q[i_fci + 1:])
        hold = ca.Function("table_plant_loop_torque", [r, tau, q],
                           [tau + ca.if_else(held, r[:n], ca.DM.zeros(n)), q_held], ["r", "tau", "q"],
                           ["tau_robot", "q_robot"])
        X, U, Q = ca.MX.sym("xr", 2 * n + nr), ca.MX.sym("tau", n), ca.MX.sym("q", self.nq)
        Tm, Hm = ca.MX.sym("t"), ca.MX.sym("h")
        R = tick(X[2 * n:], X[:n], Q, Tm, Hm)
        U1, Q1 = hold(R, U, Q)
        substep = ca.Function("table_plant_substep", [X, U, Q, Tm, Hm], [ca.vertcat(rk4(X[:2 * n], U1, Q1, Hm), R)],
                              ["xr", "tau", "q", "t", "h"], ["xr_next"])
        U2, Q2 = hold(X[2 * n:], U, Q)
        loop_outputs = ca.Function("table_plant_loop_outputs", [X, U, Q], outputs(X[:2 * n], U2, Q2),
                                   ["xr", "tau", "q"], self.OUTPUTS)
        return {"fci_compensation": comp, "loop_init": init, "loop_tick": tick, "loop_torque": hold,
                "substep": substep, "loop_outputs": loop_outputs}
