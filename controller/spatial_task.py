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
  RNS-C prescribes the whole joint acceleration, so it needs neither (both are ignored for RNS-C);
* near a singular configuration the laws' inverses are damped (``damping.threshold``, ``damping.max``; outputs
  ``damping_active``, ``damping_factor``; docs/conventions.md), so the torque stays finite;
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

INPUTS = ["theta", "theta_dot", "f_meas", "p_des", "v_des", "a_des", "f_des", "base_wrench", "c", "p"]
OUTPUTS = ["tau", "saturated", "damping_active", "damping_factor", "cond_mobility", "kinetic_energy",
           "position_error", "orientation_error", "force_error", "F_B"]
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
            Parameter("kp_posture", 0.0, "1/s2", "OS-C: gain of the null-space posture PD (0: off)", min=0.0)]
    out += [Parameter(f"q_posture[{k}]", float(q0[k - 1]), "rad", f"OS-C: posture of joint {k} the null-space "
                      f"PD pulls to") for k in range(1, desc.n + 1)]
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

    def function(self) -> ca.Function:
        n, arm = self.arm.n, self.arm
        th, thd = ca.SX.sym("theta", n), ca.SX.sym("theta_dot", n)
        f_meas, f_des = ca.SX.sym("f_meas"), ca.SX.sym("f_des")
        p_des, v_des, a_des = ca.SX.sym("p_des", 3), ca.SX.sym("v_des", 3), ca.SX.sym("a_des", 3)
        base_wrench = ca.SX.sym("base_wrench", 6)
        c, p = ca.SX.sym("c", len(self.params)), ca.SX.sym("p", arm.np)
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
        w_ref = ca.vertcat(f_ref * nrm, ca.SX.zeros(3))
        w_meas = ca.vertcat(f_meas * nrm, ca.SX.zeros(3))
        q_post = ca.vertcat(*[cp[f"q_posture[{k}]"] for k in range(1, n + 1)])
        tau_cmd, cond, ke, F_B, damp = self.law.expressions(
            th, thd, w_meas, ca.vertcat(a_ref, alpha_ref), w_ref, base_wrench, c[nt:], p,
            gravity_weight=cp["gravity_joint_space"], posture_acc=cp["kp_posture"] * (q_post - th))
        tau_max = ca.vertcat(*[cp[f"tau_max[{k}]"] for k in range(1, n + 1)])
        sat = cp["saturate"] > 0.5
        tau = ca.if_else(sat, ca.fmin(ca.fmax(tau_cmd, -tau_max), tau_max), tau_cmd)
        clipped = ca.if_else(sat, ca.mmax(ca.fabs(tau_cmd) - tau_max) > 0, 0)
        return ca.Function(f"{self.kind}_task_controller",
                           [th, thd, f_meas, p_des, v_des, a_des, f_des, base_wrench, c, p],
                           [tau, clipped, damp > 0, damp, cond, ke, ca.norm_2(P_t @ (p_des - pos)), ca.norm_2(e_R),
                            f_des - f_meas, F_B], INPUTS, OUTPUTS, {"cse": True})
