"""The spatial motion/force task: the TCP moves in a plane, presses along its normal, holds its orientation.

This turns the references of :mod:`rnsfmu.controller.path` and the measured normal force into the
inputs of the spatial laws of :mod:`rnsfmu.controller.spatial` (RNS-C or OS-C), for any serial arm:

* motion in the plane, per axis (the paper's (35)):
  a_ref = P_t (a_des + kd (v_des - v) + kp (p_des - p)), P_t = I - n n^T (the normal reference
  acceleration is 0: the surface is flat);
* orientation held at R0 (``orient.roll/pitch/yaw``, URDF convention R0 = Rz(yaw) Ry(pitch) Rx(roll)):
  alpha_ref = -kd_rot omega - kp_rot e_R, e_R = vee(R R0^T - R0 R^T) / 2 = sin(phi) k for the rotation
  phi k from R0 to R (world frame); it equals the rotation vector phi k to third order (Siciliano's
  axis-angle orientation error) and has no singularity at phi = 0;
* force along the normal (the paper's (36)): f_ref = f_des + kf (f_des - f_meas), the reference wrench of
  the surface on the TCP w_ref = [f_ref n; 0] and the measured one w_meas = [f_meas n; 0] (friction is not
  measured);
* OS-C only: the printed (5) compensates gravity only through the task-space bias G_e = M_e J M^-1 g; its
  null-space part N^T g (N^T = I - J^T J_M#^T, J_M# = M^-1 J^T M_e) is left unopposed and the arm falls
  along its self-motion. ``gravity_joint_space`` = 1 (default) adds it: tau = tau_(5) + N^T g, i.e. the
  practitioners' tau = J^T (M_e V_dot_ref + M_e (J M^-1 c - Jdot theta_dot) - w_ref) + g + tau_n. A
  null-space posture PD, tau += N^T M kp_posture (q_posture - theta) (with the law's own
  -N^T M k_null theta_dot it is robosuite's / franka_ros's posture task), is on when ``kp_posture`` > 0.
  RNS-C compensates all of gravity in (33) and ignores ``gravity_joint_space``;
* RNS-C: the same posture PD inside its null-space term, theta_dd_n += P_null kp_posture (q_posture - theta)
  (P_null = I - G M_Al of the chosen inverse, M_Al^+ or (24) by ``dyn_consistent``), damped by its own (23)
  term -P_null k_null theta_dot: ``kp_posture`` and ``k_null`` mean for RNS-C what they mean for OS-C. Without
  it nothing opposes the self-motion that a wrong model's task correction drives through M_Al^+ (docs/realism.md);
* integral action on the task (0 by default): the state z = [z_p (3); z_R (3); z_f] of the controller, with
  dz/dt = [P_t (p_des - p); e_R; f_des - f_meas] (each part only while its gain ``ki``, ``ki_rot``, ``ki_f`` is
  > 0), adds a_ref += ki P_t z_p, alpha_ref -= ki_rot z_R, f_ref += ki_f z_f, so a constant model error (the
  gravity model's above all) leaves no steady position, orientation or force error. Anti-windup: each entry
  of z is clamped to +-``integral.position_max`` / ``integral.orientation_max`` / ``integral.force_max``
  (the integral's authority is then at most ki times its limit). Sampled, z_{k+1} = clamp(z_k + T dz/dt(t_k))
  (explicit Euler over the sample interval T, the inputs held; the FMU's doStep, ``integrator_step``); in
  continuous time (Model Exchange) dz/dt is 0 where an entry sits at its limit and the rate pushes outwards
  (``integrator_rate``). With the gains 0, z stays 0 and the outputs are bit for bit those without it;
* near a singular configuration the laws' inverses are damped (``damping.threshold``, ``damping.max``; outputs
  ``damping_active``, ``damping_factor``; docs/conventions.md), so the torque stays finite;
* the FCI convention (``fci_gravity`` = 1): a Franka's torque interface adds the robot's own gravity compensation
  to the command, so the command is the law's torque minus g(q) of the controller's model (the plant's option of
  the same name adds g(q) back; with equal models the two together equal the law's torque);
* optional torque saturation (``saturate`` = 1): each tau_i clipped to +-``tau_max[i]`` (the URDF effort
  limits by default); the output ``saturated`` is 1 when a command was clipped.

Parameters: ``task_parameters(desc)`` then the law's ``spatial_controller_parameters()``, one vector ``c``.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..plant import ArmModel
from ..plant.description import ArmDescription, rpy_to_matrix
from ..plant.parameters import Parameter
from .spatial import SpatialController, spatial_controller_parameters
from .staging import select, stage

INPUTS = ["theta", "theta_dot", "f_meas", "p_des", "v_des", "a_des", "f_des", "base_wrench", "c", "p"]
INPUTS_INTEGRAL = INPUTS + ["z"]
OUTPUTS = ["tau", "saturated", "damping_active", "damping_factor", "cond_mobility", "kinetic_energy",
           "position_error", "orientation_error", "force_error", "F_B"]
OUTPUTS_INTEGRAL = OUTPUTS + ["z_rate"]
NZ = 7               # the integrator state [z_p (3); z_R (3); z_f]
INTEGRAL_NAMES = ["integral_position_x", "integral_position_y", "integral_position_z", "integral_orientation_x",
                  "integral_orientation_y", "integral_orientation_z", "integral_force"]
NO_LIMIT = 1.0e9     # N m, tau_max of a joint without an effort limit


def matrix_to_rpy(R) -> np.ndarray:
    """(roll, pitch, yaw) with R = Rz(yaw) Ry(pitch) Rx(roll) (the URDF convention; pitch in [-pi/2, pi/2])."""
    R = np.asarray(R, dtype=float)
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    if math.hypot(R[0, 0], R[1, 0]) < 1e-12:             # gimbal lock: put all of it in roll
        return np.array([math.atan2(-R[1, 2], R[1, 1]), pitch, 0.0])
    return np.array([math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])])


def task_parameters(desc: ArmDescription, normal=(0.0, 0.0, 1.0), kp=100.0, kd=10.0, kf=5.0, kp_rot=100.0,
                    kd_rot=10.0, orientation=None) -> list[Parameter]:
    """The task's parameters; ``orientation`` (a rotation matrix) defaults to the TCP's at ``desc.q0``."""
    if orientation is None:
        arm = ArmModel(desc)
        q0 = desc.q0 if desc.q0 is not None else np.zeros(desc.n)
        orientation = np.array(arm.functions()["ee"](q0, arm.layout.values)[1])
    rpy = matrix_to_rpy(orientation)
    out = [Parameter("kp", kp, "1/s2", "position gain of the in-plane motion feedback (35)", min=0.0),
           Parameter("kd", kd, "1/s", "velocity gain of the in-plane motion feedback (35)", min=0.0),
           Parameter("kf", kf, "1", "force gain of the normal force feedback (36)", min=0.0),
           Parameter("kp_rot", kp_rot, "1/s2", "orientation gain", min=0.0),
           Parameter("kd_rot", kd_rot, "1/s", "angular velocity gain", min=0.0)]
    out += [Parameter(f"surface.normal_{a}", float(normal[i]), "1", f"normal of the contact plane, world {a}",
                      min=-1.0, max=1.0) for i, a in enumerate("xyz")]
    out += [Parameter(f"orient.{k}", float(rpy[i]), "rad", f"TCP orientation to hold: {k} (URDF rpy)")
            for i, k in enumerate(("roll", "pitch", "yaw"))]
    q0 = desc.q0 if desc.q0 is not None else np.zeros(desc.n)
    out += [Parameter("gravity_joint_space", 1.0, "", "OS-C: 1 compensates all of gravity (adds N^T g), 0 only "
                      "its task-space part (the printed (5))", "Boolean"),
            Parameter("kp_posture", 0.0, "1/s2", "gain of the null-space posture PD (0: off; its damping is "
                      "k_null)", min=0.0)]
    out += [Parameter(f"q_posture[{k}]", float(q0[k - 1]), "rad", f"posture of joint {k} the null-space "
                      f"PD pulls to") for k in range(1, desc.n + 1)]
    out += [Parameter("ki", 0.0, "1/s3", "integral gain of the in-plane position error (0: off)", min=0.0),
            Parameter("ki_rot", 0.0, "1/s3", "integral gain of the orientation error (0: off)", min=0.0),
            Parameter("ki_f", 0.0, "1/s", "integral gain of the normal force error (0: off)", min=0.0),
            Parameter("integral.position_max", 0.02, "m.s", "anti-windup: limit of each entry of the position "
                      "error's integral", min=0.0),
            Parameter("integral.orientation_max", 0.1, "rad.s", "anti-windup: limit of each entry of the "
                      "orientation error's integral", min=0.0),
            Parameter("integral.force_max", 2.0, "N.s", "anti-windup: limit of the force error's integral",
                      min=0.0)]
    out += [Parameter("fci_gravity", 0.0, "", "1: the robot adds its own gravity compensation (FCI torque "
                      "interface): the command omits the law's gravity torque g(q) of its model", "Boolean")]
    out += [Parameter("saturate", 0.0, "", "1: clip each torque to +-tau_max", "Boolean")]
    out += [Parameter(f"tau_max[{k}]", float(j.effort if math.isfinite(j.effort) else NO_LIMIT), "N.m",
                      f"torque limit of joint {k} ({j.name}) for the saturation", min=0.0)
            for k, j in enumerate(desc.joints, start=1)]
    return out


def _rpy_matrix(r, p, y):
    cr, sr, cp, sp, cy, sy = ca.cos(r), ca.sin(r), ca.cos(p), ca.sin(p), ca.cos(y), ca.sin(y)
    return ca.vertcat(ca.horzcat(cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
                      ca.horzcat(sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
                      ca.horzcat(-sp, cp * sr, cp * cr))


def orientation_error(R, R0):
    """vee(R R0^T - R0 R^T) / 2 (see the module docstring)."""
    E = R @ R0.T
    return 0.5 * ca.vertcat(E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1])


class SpatialTaskController:
    """The casadi Function of the planar-contact task under law ``kind`` ('rns' or 'os') for ``desc``."""

    def __init__(self, desc: ArmDescription, kind: str, **task):
        self.desc, self.kind = desc, kind
        self.arm = ArmModel(desc)
        self.law = SpatialController(self.arm, kind)
        self.task_params = task_parameters(desc, **task)
        self.params = self.task_params + spatial_controller_parameters()
        self.names = [p.name for p in self.params]

    def _z_max(self, cp):
        return ca.vertcat(*[cp["integral.position_max"]] * 3, *[cp["integral.orientation_max"]] * 3,
                          cp["integral.force_max"])

    def integrator_step(self) -> ca.Function:
        """(z, z_rate, h, c) -> z_next = clamp(z + h z_rate, -z_max, z_max): one sample interval of the task's
        integrators (``z_rate`` the output of ``function(integral=True)`` at its start)."""
        z, rate, h, c = ca.SX.sym("z", NZ), ca.SX.sym("z_rate", NZ), ca.SX.sym("h"), ca.SX.sym("c", len(self.params))
        zmax = self._z_max({name: c[i] for i, name in enumerate(self.names)})
        return ca.Function(f"{self.kind}_integrator_step", [z, rate, h, c],
                           [ca.fmin(ca.fmax(z + h * rate, -zmax), zmax)], ["z", "z_rate", "h", "c"], ["z_next"])

    def integrator_rate(self) -> ca.Function:
        """(z, z_rate, c) -> dz/dt in continuous time: z_rate, 0 where an entry is at its limit and z_rate pushes
        it outwards (the clamp of ``integrator_step`` as a differential inclusion, for Model Exchange)."""
        z, rate, c = ca.SX.sym("z", NZ), ca.SX.sym("z_rate", NZ), ca.SX.sym("c", len(self.params))
        zmax = self._z_max({name: c[i] for i, name in enumerate(self.names)})
        stop = ca.logic_or(ca.logic_and(z >= zmax, rate > 0), ca.logic_and(z <= -zmax, rate < 0))
        return ca.Function(f"{self.kind}_integrator_rate", [z, rate, c], [ca.if_else(stop, 0, rate)],
                           ["z", "z_rate", "c"], ["z_dot"])

    def _symbols(self):
        n, arm = self.arm.n, self.arm
        return {"theta": ca.SX.sym("theta", n), "theta_dot": ca.SX.sym("theta_dot", n), "f_meas": ca.SX.sym("f_meas"),
                "p_des": ca.SX.sym("p_des", 3), "v_des": ca.SX.sym("v_des", 3), "a_des": ca.SX.sym("a_des", 3),
                "f_des": ca.SX.sym("f_des"), "base_wrench": ca.SX.sym("base_wrench", 6),
                "c": ca.SX.sym("c", len(self.params)), "p": ca.SX.sym("p", arm.np), "z": ca.SX.sym("z", NZ)}

    def _task(self, theta, theta_dot, f_meas, p_des, v_des, a_des, f_des, base_wrench, c, p, z, integral):
        """The task's references, the law's inputs and the task's outputs (a dict), as expressions of the inputs."""
        n, th, thd = self.arm.n, theta, theta_dot
        cp = {name: c[i] for i, name in enumerate(self.names)}
        nt = len(self.task_params)
        rec = self.law.rec                       # the law's own recursive kinematics (cse merges the two)
        pose = rec.pose(th, rec.unpack(p))
        pos, R = pose.p_ee, pose.R_ee
        V = rec.jacobian(pose) @ thd
        vel, omega = V[0:3], V[3:6]
        nn = ca.vertcat(cp["surface.normal_x"], cp["surface.normal_y"], cp["surface.normal_z"])
        nrm = nn / ca.norm_2(nn)
        P_t = ca.DM.eye(3) - nrm @ nrm.T
        a_ref = P_t @ (a_des + cp["kd"] * (v_des - vel) + cp["kp"] * (p_des - pos))
        R0 = _rpy_matrix(cp["orient.roll"], cp["orient.pitch"], cp["orient.yaw"])
        e_R = orientation_error(R, R0)
        alpha_ref = -cp["kd_rot"] * omega - cp["kp_rot"] * e_R
        f_ref = f_des + cp["kf"] * (f_des - f_meas)
        z_rate = None
        if integral:                             # + 0 * z with the gains 0: the sums unchanged bit for bit
            zmax = self._z_max(cp)
            zc = ca.fmin(ca.fmax(z, -zmax), zmax)
            a_ref = a_ref + cp["ki"] * (P_t @ zc[0:3])
            alpha_ref = alpha_ref - cp["ki_rot"] * zc[3:6]
            f_ref = f_ref + cp["ki_f"] * zc[6]
            on = [cp["ki"] > 0] * 3 + [cp["ki_rot"] > 0] * 3 + [cp["ki_f"] > 0]
            err = ca.vertcat(P_t @ (p_des - pos), e_R, f_des - f_meas)
            z_rate = ca.vertcat(*[ca.if_else(on[i], err[i], 0) for i in range(NZ)])
        w_ref = ca.vertcat(f_ref * nrm, ca.SX.zeros(3))
        w_meas = ca.vertcat(f_meas * nrm, ca.SX.zeros(3))
        q_post = ca.vertcat(*[cp[f"q_posture[{k}]"] for k in range(1, n + 1)])
        return {"cp": cp, "pose": pose, "law_c": c[nt:], "z_rate": z_rate,
                "law": {"th": th, "thd": thd, "w_meas": w_meas, "V_dot_ref": ca.vertcat(a_ref, alpha_ref), "w_ref": w_ref,
                        "base_wrench": base_wrench, "p": p, "posture_acc": cp["kp_posture"] * (q_post - th)},
                "errors": [ca.norm_2(P_t @ (p_des - pos)), ca.norm_2(e_R), f_des - f_meas]}

    def _tau_max(self, cp):
        return ca.vertcat(*[cp[f"tau_max[{k}]"] for k in range(1, self.arm.n + 1)])

    def function(self, integral: bool = False) -> ca.Function:
        """The law's Function (``INPUTS`` -> ``OUTPUTS``); ``integral``: with the integrator state z as a last input
        and its rate z_rate as a last output (``INPUTS_INTEGRAL``, ``OUTPUTS_INTEGRAL``). Without, z = 0. An MX graph
        whose branches are conditional calls (``_graph_function``)."""
        return self._graph_function(integral)

    def sx_function(self, integral: bool = False) -> ca.Function:
        """OS-C's ``function`` as the one SX graph it was before issue 21 (every branch computed, the eigenvalues
        always): the same outputs to the last bit, the formulation the tests compare the graph with."""
        if self.kind != "os":
            raise ValueError("sx_function: OS-C only")
        sx = self._symbols()
        z = sx.pop("z")
        task = self._task(**sx, z=z, integral=integral)
        cp, pose, law_in = task["cp"], task["pose"], task["law"]
        th, p, n = sx["theta"], sx["p"], self.arm.n
        rec = self.law.rec
        tau_cmd, cond, ke, F_B, damp = self.law.expressions(
            th, sx["theta_dot"], law_in["w_meas"], law_in["V_dot_ref"], law_in["w_ref"], sx["base_wrench"],
            task["law_c"], p, gravity_weight=cp["gravity_joint_space"], posture_acc=law_in["posture_acc"])
        g_model = rec.rnea_pass(th, ca.SX.zeros(n), None, rec.unpack(p), pose)[0]     # the model's g(q)
        tau_cmd = ca.if_else(cp["fci_gravity"] > 0.5, tau_cmd - g_model, tau_cmd)
        tau, clipped = _saturate(tau_cmd, self._tau_max(cp), cp["saturate"])
        ins = [sx[k] for k in ("theta", "theta_dot", "f_meas", "p_des", "v_des", "a_des", "f_des", "base_wrench",
                               "c", "p")]
        outs = [tau, clipped, damp > 0, damp, cond, ke, *task["errors"], F_B]
        if integral:
            return ca.Function(f"{self.kind}_task_controller_integral", ins + [z], outs + [task["z_rate"]],
                               INPUTS_INTEGRAL, OUTPUTS_INTEGRAL, {"cse": True})
        return ca.Function(f"{self.kind}_task_controller", ins, outs, INPUTS, OUTPUTS, {"cse": True})

    def _graph_function(self, integral: bool) -> ca.Function:
        """The MX graph of ``function``: the task and the law's core one SX piece (``SpatialController.rns_graph``
        / ``os_graph``), then the law's branches, the FCI compensation (only when on) and the saturation."""
        names = INPUTS_INTEGRAL if integral else INPUTS
        sx = self._symbols()
        outer = {k: ca.MX.sym(k, sx[k].sparsity()) for k in ([*sx][:-1] + (["z"] if integral else []))}
        n, rec = self.arm.n, self.law.rec

        def make(**s):
            z = s.pop("z", ca.SX.sym("z", NZ))
            task = self._task(**s, z=z, integral=integral)
            cp = task["cp"]
            extras = [*task["errors"], cp["fci_gravity"] > 0.5, self._tau_max(cp), cp["saturate"]]
            law_in = dict(task["law"], c=task["law_c"])
            if self.kind == "os":                                                 # (6)'s null-space gravity
                law_in["gravity_weight"] = cp["gravity_joint_space"]
            return law_in, tuple(extras + ([task["z_rate"]] if integral else []))
        graph = self.law.rns_graph if self.kind == "rns" else self.law.os_graph
        tau_cmd, cond, ke, F_B, damp, pos_err, rot_err, f_err, fci, tau_max, sat, *rate = graph(outer, make)

        def with_g(tau, th, p):                                                       # minus the model's g(q)
            par = rec.unpack(p)
            return (tau - rec.rnea_pass(th, ca.SX.zeros(n), None, par, rec.pose(th, par))[0],)
        tau_cmd, = select("task_fci", fci, with_g, lambda tau, th, p: (tau,), tau=tau_cmd, th=outer["theta"],
                          p=outer["p"])
        tau, clipped = stage("task_saturation", _saturate, tau_cmd=tau_cmd, tau_max=tau_max, on=sat)
        outs = [tau, clipped, damp > 0, damp, cond, ke, pos_err, rot_err, f_err, F_B] + rate
        name = f"{self.kind}_task_controller" + ("_integral" if integral else "")
        return ca.Function(name, list(outer.values()), outs, names, OUTPUTS_INTEGRAL if integral else OUTPUTS)

    def rate_function(self) -> ca.Function:
        """(``INPUTS_INTEGRAL``) -> z_rate as one SX graph: what the integrators' step needs of ``function(True)``."""
        sx = self._symbols()
        task = self._task(**sx, integral=True)
        return ca.Function(f"{self.kind}_task_rate", list(sx.values()), [task["z_rate"]], INPUTS_INTEGRAL, ["z_rate"],
                           {"cse": True})


def _saturate(tau_cmd, tau_max, on):
    """(tau, clipped): each tau_i clipped to +-tau_max_i when ``on`` > 0.5; clipped 1 when a command was."""
    sat = on > 0.5
    return (ca.if_else(sat, ca.fmin(ca.fmax(tau_cmd, -tau_max), tau_max), tau_cmd),
            ca.if_else(sat, ca.mmax(ca.fabs(tau_cmd) - tau_max) > 0, 0))
