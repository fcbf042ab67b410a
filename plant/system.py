"""The plant: the fixed-base arm in contact with the circular surface, as CasADi functions.

State x = [theta; theta_dot]. Parameters: the arm's flat vector followed by the
environment's (``ENVIRONMENT_PARAMETERS``). The EE point moves in the arm's plane
(planar arm) and the contact force acts there; no moment acts on the EE (the
"virtual passive joint" of the paper).

Functions (all SX, so that they generate compact C):

* ``ode(x, tau, q) -> x_dot``;
* ``rk4(x, tau, q, h) -> x_next``: one classical fourth-order Runge-Kutta step, tau held;
* ``outputs(x, tau, q) -> theta, theta_dot, ee_pos, ee_vel, f_normal, f_contact,
  base_force, kinetic_energy, penetration`` (``base_force``: the force the base exerts
  on link 1 under ``tau``, which a base force sensor would measure).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .description import ArmDescription, DescriptionError
from .dynamics import ArmModel
from .parameters import POSITIVE_LENGTH, POSITIVE_STIFFNESS, Parameter, override
from .contact import surface_contact


def environment_parameters(desc: ArmDescription, radius=0.5, stiffness=5.0e4, damping=5.0e2, convex=False,
                           unilateral=False) -> list[Parameter]:
    """Design page Sec. 2: circle of radius r, centre 0.5 m (r) above the initial EE point for the bowl."""
    model = ArmModel(desc)
    q0 = desc.q0 if desc.q0 is not None else np.zeros(desc.n)
    qs = ca.SX.sym("q", desc.n)
    ee = ca.Function("ee", [qs], [model.kinematics(qs, model.layout.values).p_ee])
    ee0 = np.array(ee(q0)).ravel()[list(desc.plane)]
    centre = ee0 + np.array([0.0, -radius if convex else radius])
    ax = "xyz"
    a, b = (ax[i] for i in desc.plane)
    return [
        Parameter(f"surface.centre_{a}", centre[0], "m", f"centre of the circular surface, world {a}"),
        Parameter(f"surface.centre_{b}", centre[1], "m", f"centre of the circular surface, world {b}"),
        Parameter("surface.radius", radius, "m", "radius of the circular surface", min=POSITIVE_LENGTH),
        Parameter("surface.stiffness", stiffness, "N/m", "contact spring constant K along the normal",
                  min=POSITIVE_STIFFNESS),
        Parameter("surface.damping", damping, "N.s/m", "contact damper constant D along the normal", min=0.0),
        Parameter("surface.convex", float(convex), "", "1: convex dome (material inside), 0: concave bowl",
                  "Boolean"),
        Parameter("surface.unilateral", float(unilateral), "", "1: unilateral contact f = max(0, K d + D d'), "
                                                                "0: bilateral", "Boolean"),
    ]


def rk4_step(ode, x, u, q, h):
    """One classical RK4 step of ``ode(x, u, q)`` with u held (SX or MX expressions)."""
    k1 = ode(x, u, q)
    k2 = ode(x + h / 2 * k1, u, q)
    k3 = ode(x + h / 2 * k2, u, q)
    k4 = ode(x + h * k3, u, q)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


class ArmPlant:
    """What every plant shares: the arm's parameters then the environment's, as one flat vector ``q``."""

    def _set_parameters(self, env_params: list[Parameter]) -> None:
        self.env_params = env_params
        self.params = list(self.arm.layout.parameters) + env_params
        self.names = [p.name for p in self.params]
        self.values = np.array([p.value for p in self.params])
        self.nq = len(self.params)
        self._functions = None

    def vector(self, **overrides) -> np.ndarray:
        """The default parameter vector with entries replaced by name (dots may be written ``__``)."""
        return override(self.params, overrides, "plant")


class PlantSystem(ArmPlant):
    """The arm plus the surface; ``params`` lists arm then environment parameters."""

    def __init__(self, desc: ArmDescription, **environment):
        if desc.plane is None:
            raise DescriptionError(f"arm {desc.name!r}: the plant with a circular surface needs a planar arm")
        self.desc = desc
        self.arm = ArmModel(desc)
        self.n = desc.n
        self.plane = list(desc.plane)
        self._set_parameters(environment_parameters(desc, **environment))

    def surface_model(self) -> dict:
        """The surface's default geometry (centre, radius, convex), for a controller's own surface model."""
        ax = "xyz"
        v = {p.name: p.value for p in self.params}
        a, b = (ax[i] for i in self.plane)
        return {"centre": (v[f"surface.centre_{a}"], v[f"surface.centre_{b}"]), "radius": v["surface.radius"],
                "convex": bool(v["surface.convex"])}

    def split(self, q):
        na = self.arm.np
        return q[:na], q[na:]

    def contact(self, theta, theta_dot, q, kin=None):
        p, env = self.split(q)
        kin = kin or self.arm.kinematics(theta, p)
        J = kin.J6[self.plane, :]
        pos = kin.p_ee[self.plane]
        vel = J @ theta_dot
        c = surface_contact(pos, vel, env[0:2], env[2], env[3], env[4], env[5], env[6])
        return c, pos, vel, kin

    def _wrench(self, force2):
        w = [0] * 6
        for i, axis in enumerate(self.plane):
            w[axis] = force2[i]
        return ca.vertcat(*w)

    def ode(self, x, tau, q):
        n = self.n
        theta, theta_dot = x[:n], x[n:]
        p, _ = self.split(q)
        c, _, _, kin = self.contact(theta, theta_dot, q)
        qdd = self.arm.forward_dynamics(theta, theta_dot, tau, p, self._wrench(c["force"]), kin)
        return ca.vertcat(theta_dot, qdd)

    def functions(self) -> dict[str, ca.Function]:
        if self._functions is not None:
            return self._functions
        n = self.n
        x, tau = ca.SX.sym("x", 2 * n), ca.SX.sym("tau", n)
        q, h = ca.SX.sym("q", self.nq), ca.SX.sym("h")
        ode = ca.Function("plant_ode", [x, tau, q], [self.ode(x, tau, q)], ["x", "tau", "q"], ["x_dot"])
        rk4 = ca.Function("plant_rk4", [x, tau, q, h], [rk4_step(ode, x, tau, q, h)], ["x", "tau", "q", "h"],
                          ["x_next"])
        theta, theta_dot = x[:n], x[n:]
        p, _ = self.split(q)
        c, pos, vel, kin = self.contact(theta, theta_dot, q)
        w = self._wrench(c["force"])
        qdd = self.arm.forward_dynamics(theta, theta_dot, tau, p, w, kin)
        _, base = self.arm.rnea(theta, theta_dot, qdd, p, w)
        outputs = ca.Function(
            "plant_outputs", [x, tau, q],
            [theta, theta_dot, pos, vel, c["f"], c["force"], base[self.plane], self.arm.kinetic_energy(
                theta, theta_dot, p, kin), c["delta"]],
            ["x", "tau", "q"],
            ["theta", "theta_dot", "ee_pos", "ee_vel", "f_normal", "f_contact", "base_force", "kinetic_energy",
             "penetration"])
        self._functions = {"ode": ode, "rk4": rk4, "outputs": outputs}
        return self._functions
