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

The plant is the fixed-base arm under that wrench and gravity: M(q) qdd + c + g = tau + J6^T w, solved by
the articulated-body algorithm of ``plant.recursive.RecursiveArm`` (``dynamics="expanded"``: by the expanded
matrices of ``ArmModel``, the slower independent form the tests compare with). Its parameters: the arm's (``ParameterLayout``) then the environment's
(``table_parameters``), one flat vector ``q`` as for the planar plant.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .description import ArmDescription, DescriptionError
from .dynamics import ArmModel
from .parameters import POSITIVE_STIFFNESS, Parameter
from .recursive import RecursiveArm, _cross
from .system import ArmPlant, rk4_step

S_MIN = 1e-12        # m/s, regularises |v_t| at rest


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
    """The spatial arm with its TCP in contact with a plane; ``params`` lists arm then environment parameters."""

    OUTPUTS = ["theta", "theta_dot", "ee_pos", "ee_vel", "f_normal", "f_contact", "base_wrench", "kinetic_energy",
               "penetration"]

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
        self._set_parameters(table_parameters(**environment))

    def _env(self, q):
        na = self.arm.np
        return {p.name: q[na + i] for i, p in enumerate(self.env_params)}

    def _terms(self, theta, theta_dot, tau, q):
        """Contact, TCP position and velocity, qdd, base wrench and kinetic energy at (theta, theta_dot, tau)."""
        p = q[:self.arm.np]
        if self.dynamics == "expanded":
            arm = self.arm
            kin = arm.kinematics(theta, p)
            vel = kin.J6[0:3, :] @ theta_dot
            c = plane_contact(kin.p_ee, vel, self._env(q))
            qdd = arm.forward_dynamics(theta, theta_dot, tau, p, c["wrench"], kin)
            base = lambda: arm.rnea(theta, theta_dot, qdd, p, c["wrench"])[1]              # noqa: E731
            ke = lambda: arm.kinetic_energy(theta, theta_dot, p, kin)                      # noqa: E731
            return c, kin.p_ee, vel, qdd, base, ke
        rec = self.rec
        par = rec.unpack(p)
        pose = rec.pose(theta, par)
        V, _ = rec.velocities(theta, theta_dot, pose)
        v, w = V[-1]
        vel = pose.R[-1] @ (v + _cross(w, par["ee"]))
        c = plane_contact(pose.p_ee, vel, self._env(q))
        qdd = rec.aba(theta, theta_dot, tau, par, pose, c["wrench"])
        base = lambda: rec.rnea_pass(theta, theta_dot, qdd, par, pose, wrench_ee=c["wrench"])[1]  # noqa: E731
        ke = lambda: rec.kinetic_energy(theta, theta_dot, p)                                    # noqa: E731
        return c, pose.p_ee, vel, qdd, base, ke

    def ode(self, x, tau, q):
        n = self.n
        _, _, _, qdd, _, _ = self._terms(x[:n], x[n:], tau, q)
        return ca.vertcat(x[n:], qdd)

    def step_function(self, h: float, substeps: int) -> ca.Function:
        """One macro step of ``substeps`` RK4 steps of ``h`` (tau held): (x, tau, q) -> x_next, an MX graph
        that calls the compact ``rk4`` Function (what the FMU's doStep does; for the benchmark)."""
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
        q, h = ca.SX.sym("q", self.nq), ca.SX.sym("h")
        ode = ca.Function("table_plant_ode", [x, tau, q], [self.ode(x, tau, q)], ["x", "tau", "q"], ["x_dot"],
                          {"cse": True})
        # RK4 as an MX graph calling the compact SX ODE four times: the generated C keeps one copy of the
        # dynamics (about 2x faster than the four copies inlined into one SX function, measured)
        X, T, Q, H = ca.MX.sym("x", 2 * n), ca.MX.sym("tau", n), ca.MX.sym("q", self.nq), ca.MX.sym("h")
        rk4 = ca.Function("table_plant_rk4", [X, T, Q, H], [rk4_step(ode, X, T, Q, H)], ["x", "tau", "q", "h"],
                          ["x_next"])
        theta, theta_dot = x[:n], x[n:]
        c, pos, vel, _, base, ke = self._terms(theta, theta_dot, tau, q)
        outputs = ca.Function(
            "table_plant_outputs", [x, tau, q],
            [theta, theta_dot, pos, vel, c["f"], c["force"], base(), ke(), c["delta"]], ["x", "tau", "q"],
            self.OUTPUTS, {"cse": True})
        self._functions = {"ode": ode, "rk4": rk4, "outputs": outputs}
        return self._functions
