"""The spatial motion/force control laws RNS-C (32)-(33) and OS-C (5)-(6) for a 7-DOF arm (the Panda).

The spatial counterpart of :mod:`rnsfmu.controller.laws`: the task is the full 6-D pose of the EE
frame (n - m = 1 redundant DOF for the Panda), and the task frame is left to the caller, who supplies
the reference acceleration and the reference contact wrench directly.

Inputs (``INPUTS``), all spatial vectors [linear; angular]:
  theta, theta_dot (n)  the measured joint state;
  w_meas (6)            the measured contact wrench that the environment applies ON the EE, world frame,
                        moment about the EE point (the plant's ``w_ee`` of ``ArmModel.forward_dynamics``);
  V_dot_ref (6)         the reference EE acceleration [a; alpha] in the world frame: a the classical
                        acceleration of the EE point, alpha the angular acceleration, i.e. the law
                        promises J6 theta_dd + J6dot theta_dot = V_dot_ref (J6: ``ArmModel`` Jacobian);
  w_ref (6)             the reference contact wrench ON the EE (same frame/point as w_meas): the law
                        presses so that the environment's wrench becomes w_ref (planar: f_ref n_out);
  base_wrench (6)       the measured base reaction (``ArmModel.rnea``'s ``base_wrench``: the wrench the
                        base exerts on link 1, moment about the world origin), for fb_mode = 1 (delayed);
  c                     the controller parameters (``spatial_controller_parameters()``; one vector for both
                        laws, OS-C ignores the RNS-only entries), p the arm parameters (incl. m0, gravity).
Outputs (``OUTPUTS``): tau (n), cond_mobility (the 2-norm condition number of the 6x6 mobility tensor
J M^-1 J^T, frame-independent under rotations), kinetic_energy (1/2 theta_dot^T M theta_dot), F_B (6; the
wrench of the world on B at B's origin in B's = the world frame; zeros for OS-C).

OS-C (world frame at the EE point, J = J6):
  F_ref = M_e V_dot_ref + C_e + G_e - w_ref,      M_e = (J M^-1 J^T)^-1,
  C_e = M_e (J M^-1 c - J6dot theta_dot),  G_e = M_e J M^-1 g,
  tau = J^T F_ref + (I - J^T J_M#^T)(-M k_null theta_dot),   J_M# = M^-1 J^T M_e              (5)-(6)
  With w = w_ref: M theta_dd = tau - c - g + J^T w gives J theta_dd + J6dot theta_dot = V_dot_ref.
  (As in the planar OS-C, the measured wrench does not enter; w_meas and base_wrench are unused.)

RNS-C (the model of plant/rns_spatial.py, everything in A's = the EE frame, R = R_ee, R6 = diag(R, R)):
  V_A = J_A theta_dot (body twist of A, B at rest), the reference body acceleration
    V_A_dot_ref = R6^T V_dot_ref - [w_A x v_A; 0]   (d/dt of R6^T V_world: the frame rotates with w),
  F_A_ref = R6^T w_ref (the moment stays about the EE point, only rotated),
  theta_dd_p = G (F_A_ref - M_A V_A_dot_ref + T F_B - C_A - G_A),  G = M_Al^+ (or (24))          (32)
  tau        = M_Al^T V_A_dot_ref + M_l (theta_dd_p + theta_dd_n) - J_B^T F_B + c_l + g_l          (33)
  theta_dd_n = (I - G M_Al)(a_p - k_null theta_dot) + k_rl theta_dd_RL,                     (23), (21)
    a_p = kp_posture (q_posture - theta): an optional posture PD's stiffness (the task layer's posture_acc;
    0 by default), which with (23)'s damping opposes the self-motion drift a wrong model drives;
  theta_dd_RL = (I - M_Al^+ M_Al) dM_Al^T (M_Al M_Al^T)^-1 M_Al theta_dot.
  C_A is the model's exact bias (for a body twist it is dM_A V_A + dM_Al theta_dot + V_A x* h_A), not
  the approximation of Prop. 1. The (33) motion term is M_Al^T V_A_dot_ref (the design page's default
  reading); the planar option ``printed_33`` has no spatial analogue here, since the caller supplies
  V_dot_ref as a whole, and is left out.
  F_B (``fb_mode``): 0 consistent -- the Lagrange multiplier of v_B = 0 under the very torque computed,
  with the measured contact wrench (tau = tau0 + Gamma F_B, F_B = F0 + Lam tau: the 6x6 affine loop,
  solved exactly, see below); 1 delayed -- base_wrench minus B's weight [m0 g; c0 x m0 g]; 2 zero
  (with gravity on and m0 = 1e4 the zero mode is far off: F_B ~ m0 g). Modes 1 and 2 evaluate (33) as
  written.
  The consistent loop is not formed as (I - Lam Gamma) F_B = F0 + Lam tau0: Gamma = M_l G T - J_B^T and
  Lam are small differences of m0-sized terms (Gamma ~ 1e-4 from O(1) entries), and (33) sums torques of
  ~m0 g that cancel to ~10 N m; that loses 3-5 digits (measured task-acceleration errors ~1e-9 in numpy
  with an SVD pinv, ~6e-8 in SX with ca.solve/ca.inv; the wrist's small inertia amplifies torque errors).
  The same fixed point, evaluated without m0-sized cancellations:
  subtracting the law's (10)-(11) from the plant's (same F_B) gives M5 [E; e] = [dF; 0], dF = F_A_meas -
  F_A_ref, E = V_A_dot - V_A_dot_ref, e = theta_dd - theta_dd_d; with d = E - J e this is
    M e + K^T d = J^T dF,  K e + M_A d = dF,   M = [J; I]^T M5 [J; I] (= M_N), K = M_A J + M_Al,
  solved through D = M_A - K M^-1 K^T (m0-sized, no cancellation). The plant's constraint then fixes the
  designed acceleration theta_dd_d = theta_dd_n + G x in range(G) + theta_dd_n:
    J G x = V_A_dot_ref - Jdot_qd - J theta_dd_n + d,
  and tau = M (theta_dd_d + e) + b_N - J^T F_A_meas (the fixed-base inverse dynamics of the motion that
  results), F_B = T^-1 (M_A V_A_dot_ref + M_Al theta_dd_d + C_A + G_A - F_A_ref) (from (32)); both equal
  (32)-(33) with the exact loop solution (tested: fb_mode 1 fed the resulting base wrench reproduces tau).
  With w = w_ref the closed loop is (10)-(11) with theta_dd = theta_dd_d, V_A_dot = V_A_dot_ref, so the
  task acceleration is exact and (I - G M_Al) theta_dd = (I - G M_Al) theta_dd_n.
  Option ``tilde_without_base`` zeroes m0 only: with I0 also removed, joint 1 would move no inertia and
  M_l, M5 would be singular.
  Linear algebra: unrolled Cholesky (SPD matrices) and Householder QR (M_Al^+ = Q R^-T from M_Al^T = Q R,
  I - M_Al^+ M_Al = I - Q Q^T; J G) instead of ca.solve / ca.inv, which lose digits here (controller/linalg.py).

cond_mobility: SX has no eigenvalue solver, so the eigenvalues of the symmetric 6x6 matrix are computed by
a fixed number (``LAW_SWEEPS``; ``linalg.sym_eig_jacobi``) of unrolled Jacobi sweeps (exact to round-off for the
matrices met here, tested against numpy); cond = max/min of the diagonal. The matrix mixes units
(1/kg, 1/(kg m), 1/(kg m^2) blocks), so its condition number depends on the length unit.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from ..plant import ArmModel, SpatialRNSModel, panda
from ..plant.description import DescriptionError
from ..plant.algebra import force_to_parent
from ..plant.recursive import RecursiveArm, dM_Al_T_times, rns_terms
from ..plant.parameters import Parameter, override
from .kinds import KINDS, check_kind
from .staging import select, stage
from .linalg import (back_substitute, blkdiag2, chol_solve, chol_solve_fast, cholesky, cond_spd_trig,
                     damped_right_inverse, damping_spd, far_from_singular, gram, householder_qr, pinv_wide, qr_solve,
                     qr_solve_vec, trace_scale, tri_solve)

INPUTS = ["theta", "theta_dot", "w_meas", "V_dot_ref", "w_ref", "base_wrench", "c", "p"]
OUTPUTS = ["tau", "cond_mobility", "kinetic_energy", "F_B", "damping_factor"]
LAW_SWEEPS = 5          # the laws' cond_mobility: converged to round-off after 5 round-robin sweeps on the Panda


def spatial_controller_parameters() -> list[Parameter]:
    """The controller parameters of both spatial laws, in the order of the vector ``c``."""
    return [
        Parameter("k_null", 0.0, "1/s", "null-space joint damping K = k_null I: (23) for RNS-C, (6) for OS-C",
                  min=0.0),
        Parameter("k_rl", 0.0, "1", "RNS-C: gain of the reactionless integrability acceleration (21); 1 = on",
                  min=0.0),
        Parameter("fb_mode", 0.0, "", "RNS-C F_B: 0 consistent (Lagrange multiplier under this torque), "
                                      "1 delayed (measured base wrench), 2 zero", "Integer", min=0, max=2),
        Parameter("tilde_without_base", 0.0, "", "RNS-C: 1 reads the tilde matrices of (34) without the base's "
                                                 "mass (m0 = 0, I0 kept)", "Boolean"),
        Parameter("dyn_consistent", 0.0, "", "RNS-C: 1 uses the dynamically consistent inverse (24) in place "
                                             "of M_Al^+", "Boolean"),
        Parameter("damping.threshold", DAMPING_THRESHOLD, "1", "damped inverses act when the mobility tensor's "
                  "eigenvalue ratio falls below this (0: never)", min=0.0, max=1.0),
        Parameter("damping.max", DAMPING_MAX, "1", "largest damping lambda^2, relative to each matrix's scale",
                  min=0.0, max=1.0),
    ]


# Damped inverses near singular configurations (docs/conventions.md): the 6x6 mobility tensor mixes units
# (1/kg, 1/(kg m), 1/(kg m^2)), so its eigenvalue ratio is that of SI units; the Panda study stays above 2e-4.
DAMPING_THRESHOLD = 1e-7
DAMPING_MAX = 1e-3


def damping(A, cp, sweeps: int = LAW_SWEEPS):
    """(cond, factor, lambda^2 of A) for the symmetric positive semi-definite mobility tensor A: the rule of
    ``linalg.damping_spd`` with the law's ``damping.threshold`` and ``damping.max`` (cond capped at COND_MAX)."""
    return damping_spd(A, cp["damping.threshold"], cp["damping.max"], sweeps)


def spatial_controller_vector(**overrides) -> np.ndarray:
    """The vector ``c`` with some entries replaced, by name (e.g. ``k_null=1.0``)."""
    return override(spatial_controller_parameters(), overrides, "spatial controller")


class SpatialController:
    """Builds the casadi Function of one spatial law ('rns' or 'os') for a spatial arm (e.g. the Panda)."""

    def __init__(self, arm: ArmModel, kind: str, expanded: bool = False):
        """``expanded``: build from the expanded matrices of ArmModel / SpatialRNSModel (the first version, kept
        for comparison: same outputs, ~4x the generated C) instead of the recursive dynamics (plant/recursive.py)."""
        check_kind(kind)
        self.arm, self.kind, self.expanded = arm, kind, expanded
        self.rns = SpatialRNSModel(arm)
        self.rec = RecursiveArm(arm.desc)
        self.params = spatial_controller_parameters()
        self.names = [p.name for p in self.params]
        self.index = {n: i for i, n in enumerate(self.names)}
        self.values = np.array([p.value for p in self.params])

    def vector(self, **overrides) -> np.ndarray:
        return spatial_controller_vector(**overrides)

    def symbols(self):
        n = self.arm.n
        return [ca.SX.sym("theta", n), ca.SX.sym("theta_dot", n), ca.SX.sym("w_meas", 6),
                ca.SX.sym("V_dot_ref", 6), ca.SX.sym("w_ref", 6), ca.SX.sym("base_wrench", 6),
                ca.SX.sym("c", len(self.params)), ca.SX.sym("p", self.arm.np)]

    def function(self) -> ca.Function:
        if self.kind == "rns" and not self.expanded:
            return self._rns_function()                       # an MX graph whose branches are conditional calls
        if self.kind == "os" and not self.expanded:
            return self._os_function()                        # an MX graph: the eigenvalues only where needed
        args = self.symbols()
        th, thd, w_meas, V_dot_ref, w_ref, base_wrench, c, p = args
        suffix = "_expanded" if self.expanded else ""
        outs = self.expressions(*args)
        # cse: the model's expressions share many identical sub-graphs; merging them is exact
        return ca.Function(f"{self.kind}_spatial_controller{suffix}", args, list(outs), INPUTS, OUTPUTS,
                           {"cse": True})

    def expressions(self, th, thd, w_meas, V_dot_ref, w_ref, base_wrench, c, p, gravity_weight=None,
                    posture_acc=None):
        """(tau, cond_mobility, kinetic_energy, F_B, damping_factor) as expressions of the law's inputs (``INPUTS``).

        OS-C: ``gravity_weight`` g_w and ``posture_acc`` a_p add the null-space torque N^T (g_w g + M a_p),
        N^T = I - J^T J_M#^T: g_w = 1 compensates the null-space part of gravity that the printed (5) leaves (its
        task-space bias holds only the part that maps into the task), a_p = kp (q_posture - theta) is a posture
        PD's acceleration (its damping: the law's own k_null term). RNS-C ignores ``gravity_weight`` (it
        compensates all of gravity) and adds a_p to its null-space acceleration: theta_dd_n = P_null (a_p -
        k_null theta_dot) + k_rl theta_dd_RL (P_null = I - G M_Al of the chosen inverse), a posture PD with
        the damping of (23); a_p = 0 leaves (23) bit for bit.
        """
        cp = {name: c[i] for i, name in enumerate(self.names)}
        if self.kind == "os":
            if self.expanded:
                if gravity_weight is not None or posture_acc is not None:
                    raise DescriptionError("the expanded OS-C has no null-space torque terms")
                return (*self._os_expanded(th, thd, w_ref, V_dot_ref, cp, p), ca.SX(0))
            return self._os(th, thd, w_ref, V_dot_ref, cp, p, gravity_weight, posture_acc)
        if self.expanded:
            if posture_acc is not None:
                raise DescriptionError("the expanded RNS-C has no posture term")
            return (*self._rns_expanded(th, thd, w_meas, V_dot_ref, w_ref, base_wrench, cp, p), ca.SX(0))
        law = self._rns_function(posture=posture_acc is not None)   # SX arguments: its branches as SX if_else
        args = [th, thd, w_meas, V_dot_ref, w_ref, base_wrench, c, p] + ([posture_acc] if posture_acc is not None else [])
        return tuple(law(*args))

    # ----------------------------------------------------------------- OS-C (recursive dynamics)
    def _os(self, th, thd, w_ref, V_dot_ref, cp, p, gravity_weight=None, posture_acc=None):
        """(5)-(6) rearranged without explicit inverses (L L^T = M, Y = L^-1 J^T, J M^-1 J^T = Y^T Y):
        tau = J^T (M_e (V_dot_ref + J M^-1 (c + g) - J6dot qd + k J qd) - w_ref) - k M qd, since
        (I - J^T J_M#^T)(-M k qd) = -k M qd + k J^T M_e J qd. One SX graph: ``_os_core``, the damping rule,
        ``_os_tail`` (``os_graph``: the same pieces, the eigenvalues only near a singularity)."""
        k = self._os_core(th, thd, w_ref, V_dot_ref, cp, p, gravity_weight, posture_acc)
        cond, factor, lam2 = damping(k["mobility"], cp)
        tau = _os_tail(**{n: k[n] for n in OS_TAIL if n in k}, lam2=lam2)
        return tau, cond, k["ke"], ca.SX.zeros(6), factor

    OS_CORE = ("J", "mobility", "z", "w_ref", "k", "Mqd", "tau_n", "ke", "far")

    def _os_core(self, th, thd, w_ref, V_dot_ref, cp, p, gravity_weight=None, posture_acc=None) -> dict:
        """OS-C up to its damping rule (SX): the model terms, the mobility tensor, the task solve's right-hand side
        z; ``far``: ``linalg.far_from_singular`` of the mobility tensor (1: the damping factor is 0); ``tau_n``
        only with a null-space torque term."""
        rec, n = self.rec, self.arm.n
        par = rec.unpack(p)
        pose = rec.pose(th, par)
        b, _, V, A = rec.rnea_pass(th, thd, None, par, pose)            # c + g
        M = rec.crba(th, par, pose)[0]
        Rn = pose.R[-1]
        Jdqd = rec.ee_bias(pose, par, [V[-1]], [(A[-1][0] + Rn.T @ par["gravity"], A[-1][1])])[0]
        J = rec.jacobian(pose)
        L = cholesky(M)
        Y = tri_solve(L, J.T)
        mobility = gram(Y)
        k = cp["k_null"]
        Mqd = M @ thd
        z = V_dot_ref + Y.T @ tri_solve(L, b) - Jdqd + k * (J @ thd)
        out = {"J": J, "mobility": mobility, "w_ref": w_ref, "k": k, "Mqd": Mqd, "ke": 0.5 * ca.dot(thd, Mqd),
               "far": far_from_singular(mobility, cp["damping.threshold"])}
        tau_n = ca.SX.zeros(n)                    # N^T y = y - J^T M_e J M^-1 y, folded into the task solve
        if gravity_weight is not None:
            tau_n = tau_n + gravity_weight * rec.rnea_pass(th, 0 * thd, None, par, pose)[0]
        if posture_acc is not None:
            tau_n = tau_n + M @ posture_acc
        if gravity_weight is not None or posture_acc is not None:
            z = z - Y.T @ tri_solve(L, tau_n)
            out["tau_n"] = tau_n
        out["z"] = z
        return out

    def os_graph(self, outer: dict, make) -> tuple:
        """OS-C as an MX graph of the MX values ``outer``, as ``rns_graph`` (``make``'s law inputs may add
        ``gravity_weight``): the core one SX piece, the damping factor a conditional call (the Jacobi eigenvalues
        only when ``far_from_singular`` cannot prove it 0), the tail; cond_mobility a piece of its own, so that a
        Function of the torque alone does not compute it. The same operations on the same values as ``_os``."""
        keys = []                                 # the core's values, in order (tau_n only with a null-space term)

        def core(**sx):
            law_in, extras = make(**sx)
            c = law_in.pop("c")
            cp = {name: c[i] for i, name in enumerate(self.names)}
            law_in.pop("w_meas", None), law_in.pop("base_wrench", None)
            vals = self._os_core(cp=cp, **law_in)
            keys[:] = [key for key in self.OS_CORE if key in vals] + ["threshold", "dmax"]
            vals.update(threshold=cp["damping.threshold"], dmax=cp["damping.max"])
            return tuple(vals[key] for key in keys) + tuple(extras)
        outs = stage(f"{self.kind}_spatial_core", core, **outer)
        k = dict(zip(keys, outs))
        factor, lam2 = select("os_damping", k["far"], _os_undamped, _os_damping, A=k["mobility"],
                              threshold=k["threshold"], dmax=k["dmax"])
        cond, = stage("os_cond", _os_cond, A=k["mobility"], threshold=k["threshold"], dmax=k["dmax"])
        tau, = stage("os_tail", lambda **a: (_os_tail(**a),), **{n: k[n] for n in OS_TAIL if n in k}, lam2=lam2)
        return (tau, cond, k["ke"], ca.MX.zeros(6), factor) + tuple(outs[len(keys):])

    def _os_function(self) -> ca.Function:
        """The Function of OS-C (``INPUTS`` -> ``OUTPUTS``) as the MX graph of ``os_graph``."""
        outer = {name: ca.MX.sym(name, s.sparsity()) for name, s in zip(INPUTS, self.symbols())}

        def make(**sx):
            return ({"th": sx["theta"], "thd": sx["theta_dot"], "V_dot_ref": sx["V_dot_ref"], "w_ref": sx["w_ref"],
                     "c": sx["c"], "p": sx["p"]}, ())
        return ca.Function(f"{self.kind}_spatial_controller", list(outer.values()), list(self.os_graph(outer, make)),
                           INPUTS, OUTPUTS)

    # ----------------------------------------------------------------- RNS-C (recursive dynamics)
    # The law as an MX graph of SX pieces (controller/staging.py): the core (the model terms, the singularity
    # measure, M_Al's QR, (21)) always runs; the parameter options (fb_mode, dyn_consistent) and the damped inverses
    # are conditional calls, so the branches that are off cost nothing (issue 21 item 1). Each piece performs the
    # operations of the one-graph law on the same values. The damped (M_Al^+)^T theta_dot of (21) stays in the core
    # with its undamped side: the recursion of (21) after it needs the pose. The algebra: the law of _rns_expanded
    # with the terms of plant.recursive.rns_terms, rearranged to act on vectors: G x for x = (J G)^-1 r is
    # B (J B)^-1 r with G = B C (C invertible: B = Q for M_Al^+ = Q R^-T, B = M_l^-1 M_Al^T for (24)); tau0 + Gamma F
    # = M_Al^T V + M_l (G (r0 + T F) + theta_dd_n) + c_l + g_l - J_B^T F; K = T F_crba (m0-free); M^-1 through
    # L L^T = M. Measured (rnsfmu bench's C harness, CPU time): the Panda's law 7.1 -> 6.3 us, its FMU's output
    # 6.6-7.3 -> 6.1-6.3 us, the same outputs to the last bit at the bench's inputs.
    CORE = ("M_A", "M_Al", "M_l", "J", "M", "b_N", "K", "R", "p_ee", "CG_A", "cg_l", "J_B", "Jdot_qd", "V_A_dot_ref",
            "F_A_ref", "F_A_meas", "L", "YJ", "Q", "Rq", "thdd_RL", "v_null", "F_given", "TF", "r0", "dF", "lam2_A",
            "cond", "ke", "factor", "k_rl", "dmax", "dyn", "active", "cons")

    def _rns_core(self, th, thd, w_meas, V_dot_ref, w_ref, base_wrench, cp, p, posture_acc=None) -> dict:
        """The values of ``CORE`` (SX): the law up to its branches."""
        rec = self.rec
        lay = self.arm.layout.index
        m0 = p[lay["base.mass"]] * (1 - cp["tilde_without_base"])
        t = rns_terms(rec, th, thd, p, base_mass=m0)
        M_Al, M = t["M_Al"], t["M_N"]
        R, p_ee = t["R_ee"], t["p_ee"]
        V_A = t["V_A"]
        RT = R.T

        def to_A(w):                                          # R6^T w
            return ca.vertcat(RT @ w[0:3], RT @ w[3:6])

        V_A_dot_ref = to_A(V_dot_ref) - ca.vertcat(ca.cross(V_A[3:6], V_A[0:3]), ca.SX.zeros(3))
        F_A_ref, F_A_meas = to_A(w_ref), to_A(w_meas)
        L = cholesky(M)
        YJ = tri_solve(L, t["J"].T)
        cond, factor, _ = damping(gram(YJ), cp)               # J M^-1 J^T in frame A: the singularity measure
        active = factor > 0
        AAt = M_Al @ M_Al.T
        lam2_A = cp["damping.max"] * factor * trace_scale(AAt)   # relative to M_Al M_Al^T's scale
        Q, Rq = householder_qr(M_Al.T)                        # M_Al^+ = Q Rq^-T, I - M_Al^+ M_Al = I - Q Q^T
        # (M_Al^+)^T thd = Rq^-1 Q^T thd (damped: (M_Al M_Al^T + lam2 I)^-1 M_Al thd)
        y = ca.if_else(active, chol_solve_fast(AAt + lam2_A * ca.DM.eye(6), M_Al @ thd), back_substitute(Rq, Q.T @ thd))
        thdd_RL = _p_pinv(Q, dM_Al_T_times(rec, t, thd, y))    # (dM_Al/dt)^T y without differentiating the graph
        v_null = -cp["k_null"] * thd                                          # (23)
        if posture_acc is not None:                                           # + the posture PD's stiffness
            v_null = v_null + posture_acc
        # delayed / zero F_B: (33) as written
        g = t["par"]["gravity"]
        c0 = t["par"]["base_com"]
        F_del = base_wrench - ca.vertcat(m0 * g, ca.cross(c0, m0 * g))         # minus B's weight
        mode = cp["fb_mode"]
        F_given = ca.if_else(mode < 1.5, F_del, ca.SX.zeros(6))
        TF = ca.vertcat(RT @ F_given[0:3], RT @ (F_given[3:6] - ca.cross(p_ee, F_given[0:3])))   # T F_given
        r0 = F_A_ref - t["M_A"] @ V_A_dot_ref - t["CG_A"]
        return {"M_A": t["M_A"], "M_Al": M_Al, "M_l": t["M_l"], "J": t["J"], "M": M, "b_N": t["b_N"], "K": t["K"],
                "R": R, "p_ee": p_ee, "CG_A": t["CG_A"], "cg_l": t["cg_l"], "J_B": t["J_B"], "Jdot_qd": t["Jdot_qd"],
                "V_A_dot_ref": V_A_dot_ref, "F_A_ref": F_A_ref, "F_A_meas": F_A_meas, "L": L, "YJ": YJ, "Q": Q,
                "Rq": Rq, "thdd_RL": thdd_RL, "v_null": v_null, "F_given": F_given, "TF": TF, "r0": r0,
                "dF": F_A_meas - F_A_ref, "lam2_A": lam2_A, "cond": cond, "ke": 0.5 * ca.dot(thd, M @ thd),
                "factor": factor, "k_rl": cp["k_rl"], "dmax": cp["damping.max"], "dyn": cp["dyn_consistent"] > 0.5,
                "active": active, "cons": mode < 0.5}

    def _rns_tail(self, k: dict):
        """(tau, F_B) of RNS-C from the core's values ``k`` (MX): (32)-(33) through the branches of the options."""
        dyn = k["dyn"]
        # (24): Y = M_l^-1 M_Al^T, W = M_Al Y (damped near singularities), only with dyn_consistent
        Y, W_d = select("rns_dyn_inverse", dyn, _dyn_inverse, _no_dyn_inverse, M_l=k["M_l"], M_Al=k["M_Al"],
                        factor=k["factor"], dmax=k["dmax"])
        thdd_n, = select("rns_null", dyn, _null_dyn, _null_pinv, v=k["v_null"], Y=Y, W_d=W_d, M_Al=k["M_Al"],
                         Q=k["Q"], k_rl=k["k_rl"], thdd_RL=k["thdd_RL"])                    # (23) + (21)
        B = ca.if_else(dyn, Y, k["Q"])
        both = dict(k, Y=Y, W_d=W_d, thdd_n=thdd_n, B=B)
        for key in ("cons", "cond", "ke"):
            both.pop(key)
        return select("rns_fb_mode", k["cons"], _consistent, _given, sx=False, **both)

    def _rns_outputs(self, k: dict):
        tau, F_B = self._rns_tail(k)
        return tau, k["cond"], k["ke"], F_B, k["factor"]

    def rns_graph(self, outer: dict, make) -> tuple:
        """RNS-C as an MX graph of the MX values ``outer`` ({name: MX}): ``make(**SX symbols of outer)`` gives the
        law's inputs ({"th", "thd", "w_meas", "V_dot_ref", "w_ref", "base_wrench", "c", "p", "posture_acc"}, the
        law's own c) and a tuple of extra SX expressions, computed in the core (sharing its subexpressions);
        returns (tau, cond_mobility, kinetic_energy, F_B, damping_factor, *extras)."""
        def core(**sx):
            law_in, extras = make(**sx)
            c = law_in.pop("c")
            cp = {name: c[i] for i, name in enumerate(self.names)}
            vals = self._rns_core(cp=cp, **law_in)
            return tuple(vals[name] for name in self.CORE) + tuple(extras)
        outs = stage(f"{self.kind}_spatial_core", core, **outer)
        k = dict(zip(self.CORE, outs))
        return self._rns_outputs(k) + tuple(outs[len(self.CORE):])

    def _rns_function(self, posture: bool = False) -> ca.Function:
        """The Function of RNS-C (``INPUTS`` [+ posture_acc] -> ``OUTPUTS``) as the MX graph of ``rns_graph``."""
        names = INPUTS + (["posture_acc"] if posture else [])
        outer = {name: ca.MX.sym(name, s.sparsity()) for name, s in zip(names, self.symbols() + (
            [ca.SX.sym("posture_acc", self.arm.n)] if posture else []))}

        def make(**sx):
            return ({"th": sx["theta"], "thd": sx["theta_dot"], "w_meas": sx["w_meas"], "V_dot_ref": sx["V_dot_ref"],
                     "w_ref": sx["w_ref"], "base_wrench": sx["base_wrench"], "c": sx["c"], "p": sx["p"],
                     "posture_acc": sx.get("posture_acc")}, ())
        outs = self.rns_graph(outer, make)
        return ca.Function(f"{self.kind}_spatial_controller", list(outer.values()), list(outs), names, OUTPUTS)

    # ----------------------------------------------------------------- OS-C (expanded, for comparison)
    def _os_expanded(self, th, thd, w_ref, V_dot_ref, cp, p):
        arm, n = self.arm, self.arm.n
        kin = arm.kinematics(th, p)
        J = kin.J6
        M = arm.mass_matrix(th, p, kin)
        cvec = arm.coriolis(th, thd, p)
        g = arm.gravity_vector(th, p, kin)
        Jdot_qd = arm.jdot_qd(th, thd, p, kin)
        Minv_JT = chol_solve(M, J.T)
        mobility = J @ Minv_JT
        M_e = chol_solve(mobility, ca.SX.eye(6))
        C_e = M_e @ (Minv_JT.T @ cvec - Jdot_qd)
        G_e = M_e @ (Minv_JT.T @ g)
        F_ref = M_e @ V_dot_ref + C_e + G_e - w_ref
        J_M = Minv_JT @ M_e                                   # inertia-weighted inverse J_M#
        tau = J.T @ F_ref + (ca.DM.eye(n) - J.T @ J_M.T) @ (-M @ (cp["k_null"] * thd))
        return tau, cond_spd_trig(mobility), 0.5 * ca.dot(thd, M @ thd), ca.SX.zeros(6)

    # ----------------------------------------------------------------- RNS-C (expanded, for comparison)
    def _rns_expanded(self, th, thd, w_meas, V_dot_ref, w_ref, base_wrench, cp, p):
        arm, n = self.arm, self.arm.n
        lay = arm.layout.index
        # the tilde matrices with the base (default) or, as an option, without its mass (m0 = 0; I0 is kept:
        # without it joint 1 would move no inertia, M_l and M5 would be singular)
        i_m0 = lay["base.mass"]
        p_t = ca.vertcat(p[:i_m0], p[i_m0] * (1 - cp["tilde_without_base"]), p[i_m0 + 1:])
        t = self.rns.terms(th, thd, p_t)
        M_A, M_Al, M_l, T, J_B, J = t["M_A"], t["M_Al"], t["M_l"], t["T"], t["J_B"], t["J"]
        M, b_N = t["M_N"], t["b_N"]                           # the fixed-base joint inertia and bias (B-free)
        R6 = blkdiag2(t["R_ee"])
        V_A = J @ thd
        # world [a; alpha] of the EE point -> d/dt of the body twist (frame A rotates with w_A)
        V_A_dot_ref = R6.T @ V_dot_ref - ca.vertcat(ca.cross(V_A[3:6], V_A[0:3]), ca.SX.zeros(3))
        F_A_ref, F_A_meas = R6.T @ w_ref, R6.T @ w_meas
        eye = ca.DM.eye(n)

        pinv, Q = pinv_wide(M_Al)                             # M_Al^+ and an orthonormal basis of its rows
        P_pinv = eye - Q @ Q.T                                # I - M_Al^+ M_Al
        Ml_inv_AlT = chol_solve(M_l, M_Al.T)
        dyn_inv = chol_solve(M_Al @ Ml_inv_AlT, Ml_inv_AlT.T).T          # (24)
        dyn = cp["dyn_consistent"] > 0.5
        G_inv = ca.if_else(dyn, dyn_inv, pinv)
        P_null = ca.if_else(dyn, eye - dyn_inv @ M_Al, P_pinv)
        # (21), second line: (M_Al M_Al^T)^-1 M_Al = (M_Al^+)^T
        thdd_RL = P_pinv @ (t["dM_Al"].T @ (pinv.T @ thd))
        thdd_n = P_null @ (-cp["k_null"] * thd) + cp["k_rl"] * thdd_RL            # (23) + (21)

        # delayed / zero F_B: (33) as written, tau = tau0 + Gamma F_B
        thdd0 = G_inv @ (F_A_ref - M_A @ V_A_dot_ref - t["C_A"] - t["G_A"])
        tau0 = M_Al.T @ V_A_dot_ref + M_l @ (thdd0 + thdd_n) + t["c_l"] + t["g_l"]
        Gamma = M_l @ G_inv @ T - J_B.T
        m0 = p_t[lay["base.mass"]]
        grav = ca.vertcat(*[p_t[lay[f"gravity_{a}"]] for a in "xyz"])
        c0 = ca.vertcat(*[p_t[lay[f"base.com_{a}"]] for a in "xyz"])
        F_del = base_wrench - ca.vertcat(m0 * grav, ca.cross(c0, m0 * grav))     # minus B's weight
        mode = cp["fb_mode"]
        F_given = ca.if_else(mode < 1.5, F_del, ca.SX.zeros(6))
        tau_given = tau0 + Gamma @ F_given

        # consistent F_B: the exact fixed point of tau = tau0 + Gamma F_B, F_B = multiplier(tau, w_meas),
        # evaluated without m0-sized cancellations (module docstring): the wrench mismatch dF's free-floating
        # response e (joints), d = E - J e (~ B's acceleration), then the designed theta_dd and the torque
        dF = F_A_meas - F_A_ref
        K = M_A @ J + M_Al                                    # links' momentum map (B at rest)
        Minv_JK = chol_solve(M, ca.horzcat(J.T, K.T))
        Minv_JT, Minv_KT = Minv_JK[:, :6], Minv_JK[:, 6:]
        D = M_A - K @ Minv_KT                                 # m0-sized, no cancellation
        d = chol_solve(0.5 * (D + D.T), dF - K @ (Minv_JT @ dF))
        e = Minv_JT @ dF - Minv_KT @ d
        x = qr_solve(J @ G_inv, V_A_dot_ref - t["Jdot_qd"] - J @ thdd_n + d)
        thdd_d = thdd_n + G_inv @ x                           # theta_dd_p of (32) + the null-space terms
        F_cons = t["T_inv"] @ (M_A @ V_A_dot_ref + M_Al @ thdd_d + t["C_A"] + t["G_A"] - F_A_ref)
        tau_cons = M @ (thdd_d + e) + b_N - J.T @ F_A_meas
        F_B = ca.if_else(mode < 0.5, F_cons, F_given)
        tau = ca.if_else(mode < 0.5, tau_cons, tau_given)
        cond = cond_spd_trig(J @ Minv_JT)                          # frame A: same eigenvalues as the world's
        return tau, cond, 0.5 * ca.dot(thd, M @ thd), F_B


# --------------------------------------------------------------------------- OS-C's pieces (SX, see os_graph)

OS_TAIL = ("J", "mobility", "z", "w_ref", "k", "Mqd", "tau_n")


def _os_tail(J, mobility, z, w_ref, k, Mqd, lam2, tau_n=None):
    """OS-C's torque from the core's values and the damping lam2 (0 exactly away from singularities)."""
    mobility_d = mobility + lam2 * ca.DM.eye(6)
    F = chol_solve_fast(mobility_d, z) - w_ref
    tau = J.T @ F - k * Mqd
    return tau if tau_n is None else tau + tau_n


def _os_damping(A, threshold, dmax):
    """(factor, lam2) of the damping rule (``damping``: the Jacobi eigenvalues)."""
    return damping_spd(A, threshold, dmax, LAW_SWEEPS)[1:]


def _os_undamped(A, threshold, dmax):
    """(factor, lam2) = (0, 0) where ``far_from_singular`` proved the factor 0."""
    return ca.SX(0), ca.SX(0)


def _os_cond(A, threshold, dmax):
    """cond_mobility as ``damping`` reports it."""
    return (damping_spd(A, threshold, dmax, LAW_SWEEPS)[0],)


# --------------------------------------------------------------------------- RNS-C's pieces (SX, see _rns_tail)

def _p_pinv(Q, v):
    """(I - M_Al^+ M_Al) v = v - Q Q^T v."""
    return v - Q @ (Q.T @ v)


def _dyn_inverse(M_l, M_Al, factor, dmax):
    Y = chol_solve_fast(M_l, M_Al.T)                           # M_l^-1 M_Al^T; (24) = Y W^-1, W = M_Al Y
    W = M_Al @ Y
    W = 0.5 * (W + W.T)
    return Y, W + dmax * factor * trace_scale(W) * ca.DM.eye(6)


def _no_dyn_inverse(M_l, M_Al, factor, dmax):
    return ca.SX.zeros(M_Al.shape[1], M_Al.shape[0]), ca.SX.zeros(M_Al.shape[0], M_Al.shape[0])


def _null_dyn(v, Y, W_d, M_Al, Q, k_rl, thdd_RL):                # P_null of (24)
    return (v - Y @ chol_solve_fast(W_d, M_Al @ v) + k_rl * thdd_RL,)


def _null_pinv(v, Y, W_d, M_Al, Q, k_rl, thdd_RL):               # P_null of M_Al^+
    return (_p_pinv(Q, v) + k_rl * thdd_RL,)


def _x_damped(JB, rhs, factor, dmax):
    JBt = JB @ JB.T
    return (damped_right_inverse(JB, rhs, dmax * factor * trace_scale(JBt)),)


def _x_plain(JB, rhs, factor, dmax):
    return (qr_solve_vec(JB, rhs),)


def _consistent_pre(L, K, M_A, YJ, dF, J, B, V_A_dot_ref, Jdot_qd, thdd_n):
    """The consistent F_B (the module's docstring): e, and J B x = rhs for the designed acceleration."""
    YK = tri_solve(L, K.T)
    D = M_A - gram(YK)
    yJ = YJ @ dF
    d = chol_solve_fast(0.5 * (D + D.T), dF - YK.T @ yJ)
    e = tri_solve(L, yJ - YK @ d, transpose=True)
    return e, J @ B, V_A_dot_ref - Jdot_qd - J @ thdd_n + d


def _consistent_post(thdd_n, B, x, M_A, V_A_dot_ref, M_Al, CG_A, F_A_ref, R, p_ee, M, e, b_N, J, F_A_meas):
    thdd_d = thdd_n + B @ x
    FA = M_A @ V_A_dot_ref + M_Al @ thdd_d + CG_A - F_A_ref
    F_cons = ca.vertcat(*force_to_parent(R, p_ee, (FA[0:3], FA[3:6])))      # T^-1 FA
    return M @ (thdd_d + e) + b_N - J.T @ F_A_meas, F_cons


def _consistent(**k):
    """fb_mode 0: (tau, F_B) with the consistent F_B (an MX piece: the damped solve is a branch)."""
    e, JB, rhs = stage("rns_consistent_pre", _consistent_pre, **{n: k[n] for n in (
        "L", "K", "M_A", "YJ", "dF", "J", "B", "V_A_dot_ref", "Jdot_qd", "thdd_n")})
    x, = select("rns_consistent_x", k["active"], _x_damped, _x_plain, JB=JB, rhs=rhs, factor=k["factor"],
                dmax=k["dmax"])
    return stage("rns_consistent_post", _consistent_post, x=x, e=e, **{n: k[n] for n in (
        "thdd_n", "B", "M_A", "V_A_dot_ref", "M_Al", "CG_A", "F_A_ref", "R", "p_ee", "M", "b_N", "J", "F_A_meas")})


def _g_dyn(v, Y, W_d, M_Al, Q, Rq, lam2_A, active):                  # G v for (24)
    return stage("rns_g_dyn", lambda v, Y, W_d: (Y @ chol_solve_fast(W_d, v),), v=v, Y=Y, W_d=W_d)


def _g_pinv(v, Y, W_d, M_Al, Q, Rq, lam2_A, active):                 # G v = M_Al^+ v, damped near singularities
    return select("rns_pinv", active, _pinv_damped, _pinv_plain, v=v, M_Al=M_Al, Q=Q, Rq=Rq, lam2_A=lam2_A)


def _pinv_damped(v, M_Al, Q, Rq, lam2_A):
    return (damped_right_inverse(M_Al, v, lam2_A),)


def _pinv_plain(v, M_Al, Q, Rq, lam2_A):
    return (Q @ back_substitute(Rq, v, transpose=True),)


def _given_tau(M_Al, V_A_dot_ref, M_l, Gv, thdd_n, cg_l, J_B, F_given):
    return (M_Al.T @ V_A_dot_ref + M_l @ (Gv + thdd_n) + cg_l + (-J_B).T @ F_given,)


def _given(**k):
    """fb_mode 1, 2: (tau, F_B) of (33) as written with the given F_B (an MX piece: G is a branch)."""
    Gv, = select("rns_g", k["dyn"], _g_dyn, _g_pinv, sx=False, v=k["r0"] + k["TF"], **{n: k[n] for n in (
        "Y", "W_d", "M_Al", "Q", "Rq", "lam2_A", "active")})
    tau, = stage("rns_given_tau", _given_tau, Gv=Gv, **{n: k[n] for n in (
        "M_Al", "V_A_dot_ref", "M_l", "thdd_n", "cg_l", "J_B", "F_given")})
    return tau, k["F_given"]


def build_spatial_controller(arm: ArmModel, kind: str, expanded: bool = False) -> ca.Function:
    """The casadi Function of law ``kind`` ('rns' or 'os') for the spatial arm ``arm`` (``expanded``: the first,
    expanded-matrix version, for comparison)."""
    return SpatialController(arm, kind, expanded).function()


_PANDA: dict = {}


def _panda_arm() -> ArmModel:
    if "arm" not in _PANDA:
        _PANDA["arm"] = ArmModel(panda())
    return _PANDA["arm"]


def panda_law_functions() -> dict[str, ca.Function]:
    """{"rns": RNS-C, "os": OS-C} for the Panda (built once per process)."""
    if "laws" not in _PANDA:
        arm = _panda_arm()
        _PANDA["laws"] = {kind: build_spatial_controller(arm, kind) for kind in KINDS}
    return dict(_PANDA["laws"])


def example_inputs() -> list:
    """A valid input list (``INPUTS`` order) for both Panda laws at panda().q0.

    Moving joints, the EE pressed down on a horizontal surface (the contact force on the EE is 10 N up,
    measured = reference), a small reference acceleration, the static base wrench of the pose (for the
    delayed mode), default controller parameters (consistent F_B) with k_null = 1, k_rl = 1 (every
    branch is evaluated anyway).
    """
    arm = _panda_arm()
    p = arm.layout.values.copy()
    n = arm.n
    theta = np.asarray(arm.desc.q0, dtype=float)
    theta_dot = 0.1 * np.array([1.0, -0.5, 0.3, 0.8, -0.2, 0.4, -0.6])[:n]
    w = np.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.0])
    V_dot_ref = np.array([0.05, -0.02, 0.0, 0.0, 0.1, 0.0])
    base = np.array(arm.functions()["rnea"](theta, np.zeros(n), np.zeros(n), w, p)[1]).ravel()
    return [theta, theta_dot, w.copy(), V_dot_ref, w.copy(), base, spatial_controller_vector(k_null=1.0, k_rl=1.0), p]
