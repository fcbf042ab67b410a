"""The reference of the spatial studies: a path in a plane (lines, arcs, pauses) and a force ramp.

The plane has the unit normal n (``surface.normal_*``, normalised here) and the in-plane basis
e1 = the world x axis projected on the plane (the world y axis when n is within 25 deg of x),
e2 = n x e1; for a table (n = +z) e1 = x, e2 = y and a positive arc angle is counter-clockwise
seen from above. The path starts at ``path.start_*`` (world) and runs through ``n_segments``
segments one after the other from ``path.t_start``; segment i (parameters ``seg{i}.*``) lasts
``seg{i}.duration`` and moves, on a rest-to-rest quintic s(t) in [0, 1]:

* kind 0, a pause: not at all;
* kind 1, a straight line: by (a e1 + b e2) s;
* kind 2, an arc: about the centre c = start_i + a e1 + b e2 (relative to where the segment
  starts) by the angle ``angle`` s (positive about n): displacement (I - Rot_n(angle s)) (c - start_i).

Since every segment is a displacement from where the previous one ended, the position is
p_des = start + sum_i d_i(s_i(t)), and v_des, a_des are its exact time derivatives. Unused slots
are pauses. The desired normal force is a rest-to-rest quintic 0 -> ``path.f_peak`` over
[``path.t_force``, ``path.t_force`` + ``path.t_ramp``], then constant.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..plant.description import DescriptionError
from ..plant.parameters import POSITIVE_TIME, Parameter, check_values
from .trajectory import quintic

OUTPUTS = ["p_des", "v_des", "a_des", "f_des"]
KIND = {"pause": 0, "line": 1, "arc": 2}
N_SEGMENTS = 8           # slots of the path FMU


def path_parameters(n_segments: int = N_SEGMENTS, start=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), segments=(),
                    t_start=0.0, f_peak=10.0, t_ramp=1.0, t_force=0.0) -> list[Parameter]:
    """The parameters of the path; ``segments``: dicts with kind ('pause'|'line'|'arc'), duration, a, b, angle."""
    if len(segments) > n_segments:
        raise DescriptionError(f"the path has {len(segments)} segments, more than the {n_segments} slots")
    out = [Parameter(f"path.start_{a}", float(start[i]), "m", f"start point of the path, world {a}")
           for i, a in enumerate("xyz")]
    out += [Parameter(f"surface.normal_{a}", float(normal[i]), "1", f"normal of the path's plane, world {a}",
                      min=-1.0, max=1.0) for i, a in enumerate("xyz")]
    out += [Parameter("path.t_start", float(t_start), "s", "start time of the first segment"),
            Parameter("path.f_peak", float(f_peak), "N", "desired normal force after the ramp"),
            Parameter("path.t_ramp", float(t_ramp), "s", "duration of the quintic force ramp 0 -> f_peak",
                      min=POSITIVE_TIME),
            Parameter("path.t_force", float(t_force), "s", "start time of the force ramp")]
    for i in range(1, n_segments + 1):
        seg = dict(segments[i - 1]) if i <= len(segments) else {"kind": "pause", "duration": 1.0}
        kind = seg.get("kind", "pause")
        if kind not in KIND:
            raise DescriptionError(f"segment {i}: kind {kind!r} is not one of {', '.join(KIND)}")
        out += [Parameter(f"seg{i}.kind", float(KIND[kind]), "", f"segment {i}: 0 pause, 1 line, 2 arc", "Integer",
                          min=0, max=2),
                Parameter(f"seg{i}.duration", float(seg.get("duration", 1.0)), "s", f"segment {i}: duration",
                          min=POSITIVE_TIME),
                Parameter(f"seg{i}.a", float(seg.get("a", 0.0)), "m",
                          f"segment {i}: line displacement / arc centre from the segment's start, along e1"),
                Parameter(f"seg{i}.b", float(seg.get("b", 0.0)), "m",
                          f"segment {i}: line displacement / arc centre from the segment's start, along e2"),
                Parameter(f"seg{i}.angle", float(seg.get("angle", 0.0)), "rad",
                          f"segment {i}: arc angle about the normal (counter-clockwise positive)")]
    return out


def plane_basis(n):
    """(n, e1, e2): the unit normal and the in-plane basis of the module docstring (CasADi or numpy)."""
    n = n / ca.norm_2(n)
    ref = ca.if_else(ca.fabs(n[0]) > math.cos(math.radians(25.0)), ca.vertcat(0, 1, 0), ca.vertcat(1, 0, 0))
    e1 = ref - ca.dot(n, ref) * n
    e1 = e1 / ca.norm_2(e1)
    return n, e1, ca.cross(n, e1)


def path_expressions(t, w, n_segments: int = N_SEGMENTS):
    """p_des, v_des, a_des (world 3-vectors) and f_des as expressions of t and the parameter vector w."""
    names = [p.name for p in path_parameters(n_segments)]
    v = {name: w[i] for i, name in enumerate(names)}
    n, e1, e2 = plane_basis(ca.vertcat(v["surface.normal_x"], v["surface.normal_y"], v["surface.normal_z"]))
    start = ca.vertcat(v["path.start_x"], v["path.start_y"], v["path.start_z"])
    pos, vel, acc = start, ca.SX.zeros(3), ca.SX.zeros(3)
    t0 = v["path.t_start"]
    for i in range(1, n_segments + 1):
        kind, d = v[f"seg{i}.kind"], ca.fmax(v[f"seg{i}.duration"], 1e-12)
        s, ds, dds = quintic((t - t0) / d)
        sd, sdd = ds / d, dds / d ** 2
        rel = v[f"seg{i}.a"] * e1 + v[f"seg{i}.b"] * e2
        # line: d = rel s
        line = (rel * s, rel * sd, rel * sdd)
        # arc: d = c - Rot(phi) c with c = rel (the centre seen from the segment's start), phi = angle s
        phi, phid, phidd = v[f"seg{i}.angle"] * s, v[f"seg{i}.angle"] * sd, v[f"seg{i}.angle"] * sdd
        r = -rel                                             # from the centre to the segment's start
        rot = ca.cos(phi) * r + ca.sin(phi) * ca.cross(n, r)    # Rot_n(phi) r (r is in the plane)
        perp = ca.cross(n, rot)                              # d(rot)/dphi
        arc = (rel + rot, phid * perp, phidd * perp - phid ** 2 * rot)
        for acc_list, k in ((line, 1), (arc, 2)):
            on = kind == k
            pos = pos + ca.if_else(on, acc_list[0], ca.SX.zeros(3))
            vel = vel + ca.if_else(on, acc_list[1], ca.SX.zeros(3))
            acc = acc + ca.if_else(on, acc_list[2], ca.SX.zeros(3))
        t0 = t0 + v[f"seg{i}.duration"]
    q, _, _ = quintic((t - v["path.t_force"]) / ca.fmax(v["path.t_ramp"], 1e-12))
    return pos, vel, acc, v["path.f_peak"] * q


def build_path(n_segments: int = N_SEGMENTS) -> ca.Function:
    """``path(t, w) -> p_des, v_des, a_des, f_des`` (SX)."""
    t, w = ca.SX.sym("t"), ca.SX.sym("w", len(path_parameters(n_segments)))
    return ca.Function("path", [t, w], list(path_expressions(t, w, n_segments)), ["t", "w"], OUTPUTS)


def check_path(values, n_segments: int = N_SEGMENTS) -> None:
    check_values(path_parameters(n_segments), values, "path")


def segment_ends(w, n_segments: int = N_SEGMENTS) -> np.ndarray:
    """The end time of every segment (s)."""
    names = [p.name for p in path_parameters(n_segments)]
    w = np.asarray(w, dtype=float)
    t0 = w[names.index("path.t_start")]
    return t0 + np.cumsum([w[names.index(f"seg{i}.duration")] for i in range(1, n_segments + 1)])
