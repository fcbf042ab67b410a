"""The reference generator of the studies (design page Sec. 6) as a casadi Function.

``build_trajectory(n_waypoints)`` returns the Function ``trajectory(t, w) -> x_des, v_des,
a_des, f_des`` with ``w`` the parameter vector of ``trajectory_parameters(n_waypoints)``:

* arc angle phi(t): quintic splines through the waypoints phi_0 .. phi_{N-1} [rad], segment i
  lasting ``duration_i`` [s], each with zero velocity and acceleration at both ends
  (q(s) = 10 s^3 - 15 s^4 + 6 s^5 on s in [0, 1]). Before ``t_start`` the reference is
  phi_0; after the last waypoint it holds phi_{N-1};
* x_des = radius * phi [m] is the arc length along the surface from the controller's arc
  origin (``surface.origin_angle``), v_des and a_des its first two time derivatives;
* f_des [N]: a quintic ramp 0 -> ``f_peak`` over [t_start, t_start + t_ramp], then constant.

``t_start`` delays the whole reference (motion and force). Angles are in rad (SI, as an
FMU exposes them); ``TrajectoryParameters.vector(waypoint_deg=[...])`` accepts degrees as a
convenience. All parameters are inputs of the Function, so an FMU exposes each one.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..plant.description import DescriptionError
from ..plant.parameters import POSITIVE_LENGTH, POSITIVE_TIME, Parameter, check_values, override

OUTPUTS = ["x_des", "v_des", "a_des", "f_des"]


def trajectory_parameters(n_waypoints: int = 3, waypoints=(0.0, math.radians(45.0), 0.0), durations=(3.0, 3.0),
                          radius=0.5, f_peak=10.0, t_ramp=1.0, t_start=0.0) -> list[Parameter]:
    """The named parameters of the reference, in the order of the vector ``w``.

    Default values for other ``n_waypoints`` than 3: the given sequences are cut or padded with
    their last value (durations with 1 s).
    """
    if int(n_waypoints) != n_waypoints or n_waypoints < 2:
        raise DescriptionError(f"n_waypoints must be an integer >= 2, got {n_waypoints!r}")
    n = int(n_waypoints)
    wp = list(waypoints)[:n] + [list(waypoints)[-1]] * max(0, n - len(waypoints))
    du = list(durations)[:n - 1] + [1.0] * max(0, n - 1 - len(durations))
    params = [Parameter(f"traj.waypoint{i}", float(wp[i]), "rad",
                        f"arc angle of waypoint {i} from the arc origin (positive along the tangent t)")
              for i in range(n)]
    params += [Parameter(f"traj.duration{i + 1}", float(du[i]), "s",
                         f"duration of spline segment {i + 1} (waypoint {i} -> {i + 1}); > 0", min=POSITIVE_TIME)
               for i in range(n - 1)]
    params += [
        Parameter("traj.radius", float(radius), "m", "radius of the arc: x_des = radius * arc angle",
                  min=POSITIVE_LENGTH),
        Parameter("traj.f_peak", float(f_peak), "N", "desired normal force after the ramp"),
        Parameter("traj.t_ramp", float(t_ramp), "s", "duration of the quintic force ramp 0 -> f_peak; > 0",
                  min=POSITIVE_TIME),
        Parameter("traj.t_start", float(t_start), "s", "start time of the motion and of the force ramp"),
    ]
    return params


def quintic(s):
    """q, dq/ds, d2q/ds2 of the rest-to-rest quintic on s in [0, 1] (s is clipped outside)."""
    sc = ca.fmin(ca.fmax(s, 0), 1)
    inside = ca.logic_and(s > 0, s < 1)
    q = sc ** 3 * (10 - 15 * sc + 6 * sc ** 2)
    dq = ca.if_else(inside, 30 * sc ** 2 * (1 - sc) ** 2, 0)
    ddq = ca.if_else(inside, 60 * sc * (1 - sc) * (1 - 2 * sc), 0)
    return q, dq, ddq


@dataclass(frozen=True)
class TrajectoryParameters:
    """The parameter list of one ``n_waypoints`` with name lookup and a vector helper."""

    n_waypoints: int = 3

    @property
    def params(self) -> list[Parameter]:
        return trajectory_parameters(self.n_waypoints)

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.params]

    def vector(self, waypoint_deg=None, **overrides) -> np.ndarray:
        """The default vector with entries replaced by name (``traj.`` may be omitted, dots written ``__``).

        ``waypoint_deg``: all waypoint angles at once, in degrees. Durations and t_ramp must be > 0.
        """
        values = np.array([p.value for p in self.params])
        if waypoint_deg is not None:
            wp = np.asarray(waypoint_deg, dtype=float).ravel()
            if wp.size != self.n_waypoints:
                raise DescriptionError(f"waypoint_deg needs {self.n_waypoints} angles, got {wp.size}")
            values[:self.n_waypoints] = np.radians(wp)
        values = override(self.params, overrides, "trajectory", values, prefix="traj.")
        check_vector(values, self.n_waypoints)
        return values


def check_vector(values, n_waypoints: int):
    """Refuse non-positive durations / ramp time / radius and non-finite entries (the parameters' ranges)."""
    params = trajectory_parameters(n_waypoints)
    values = np.asarray(values, dtype=float)
    if values.shape != (len(params),):
        raise DescriptionError(f"trajectory vector needs {len(params)} entries, got shape {values.shape}")
    check_values(params, values, "trajectory")


def trajectory_expressions(t, w, n_waypoints: int):
    """x_des, v_des, a_des, f_des as expressions of t and the parameter vector w."""
    n = n_waypoints
    wp = [w[i] for i in range(n)]
    du = [w[n + i] for i in range(n - 1)]
    radius, f_peak, t_ramp, t_start = (w[2 * n - 1 + i] for i in range(4))
    phi, dphi, ddphi = wp[0], 0, 0
    t0 = t_start
    for i in range(n - 1):
        d = ca.fmax(du[i], 1e-12)
        q, dq, ddq = quintic((t - t0) / d)
        delta = wp[i + 1] - wp[i]
        phi = phi + delta * q
        dphi = dphi + delta * dq / d
        ddphi = ddphi + delta * ddq / d ** 2
        t0 = t0 + du[i]
    fq, _, _ = quintic((t - t_start) / ca.fmax(t_ramp, 1e-12))
    return radius * phi, radius * dphi, radius * ddphi, f_peak * fq


def build_trajectory(n_waypoints: int = 3) -> ca.Function:
    """The casadi Function ``trajectory(t, w) -> x_des, v_des, a_des, f_des`` (SX)."""
    n_w = len(trajectory_parameters(n_waypoints))
    t, w = ca.SX.sym("t"), ca.SX.sym("w", n_w)
    outs = trajectory_expressions(t, w, int(n_waypoints))
    return ca.Function("trajectory", [t, w], list(outs), ["t", "w"], OUTPUTS)


def first_segment_end(w, n_waypoints: int) -> float:
    """t_start + duration1: the end of the first spline segment (the half cycle of the studies)."""
    w = np.asarray(w, dtype=float)
    return float(w[2 * n_waypoints + 2] + w[n_waypoints])
