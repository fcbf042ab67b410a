"""The recorded table of a run (shared by every engine), its CSV form, and the figures of design page Sec. 7.

Every engine (the reference simulation, later the FMU co-simulations) produces a
:class:`Table` with the columns of ``record_columns``; ``compute_metrics`` needs nothing but
that table plus two facts of the scenario (the controller kind and the half-cycle time), so
the figures of an FMU run are computed from its CSV exactly as the reference's.

Columns (SI units; one row per sample t_k, see ``refsim`` for the semantics):
t; theta[i]; theta_dot[i]; ee_x, ee_z (plant EE position); f_normal (measured normal force);
base_force_x, base_force_z (plant base force under the previous torque); tau[i] (applied over
[t_k, t_{k+1}]); tau_cmd[i] (computed at t_k); cond_mobility, cond_coupling, kinetic_energy,
x, v, force_error, F_B_x, F_B_z (controller diagnostics); x_des, v_des, a_des, f_des
(references); qd_norm = |theta_dot|; nullspace_J = |(I - J^+ J) theta_dot|;
nullspace_MAl = |(I - M_Al^+ M_Al) theta_dot|; nullspace_JM = sqrt(y^T M y), y = (I - J_M# J) theta_dot,
J_M# = M^-1 J^T (J M^-1 J^T)^-1 (OS-C's null-space velocity in the kinetic-energy metric).
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np




class Table:
    """Named columns over a 2-D float array (rows = samples)."""

    def __init__(self, columns, data):
        self.columns = list(columns)
        self.data = np.asarray(data, dtype=float).reshape(-1, len(self.columns))
        self._index = {c: i for i, c in enumerate(self.columns)}
        if len(self._index) != len(self.columns):
            raise ValueError("duplicate column names")

    def __len__(self):
        return self.data.shape[0]

    def __contains__(self, name):
        return name in self._index

    def __getitem__(self, name) -> np.ndarray:
        if name not in self._index:
            raise KeyError(f"no column {name!r}; columns: {', '.join(self.columns)}")
        return self.data[:, self._index[name]]

    def group(self, prefix: str) -> np.ndarray:
        """The columns prefix[1], prefix[2], ... as an (rows, n) array."""
        cols = [i for c, i in self._index.items() if c.startswith(prefix + "[")]
        return self.data[:, cols]

    def write_csv(self, path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(self.columns)
            for row in self.data:
                w.writerow([repr(float(v)) for v in row])   # repr: round-trips every double exactly
        return path

    @classmethod
    def read_csv(cls, path) -> "Table":
        with open(path, newline="") as fh:
            r = csv.reader(fh)
            header = next(r)
            rows = [[float(v) for v in row] for row in r if row]
        return cls(header, np.array(rows, dtype=float).reshape(-1, len(header)))


def at(t: np.ndarray, y: np.ndarray, when: float) -> float:
    """y at the sample nearest to ``when``; NaN when ``when`` lies outside the run."""
    i = int(np.argmin(np.abs(t - when)))
    if len(t) > 1 and abs(t[i] - when) > 0.5 * abs(t[1] - t[0]) + 1e-12:
        return math.nan
    return float(y[i])








def _clean(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


def write_json(metrics: dict, path) -> Path:
    """NAME.json: the figures, one number each (null for NaN), by name; their units and the run's provenance are in
    the sidecar NAME.meta.json (``write_meta``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else float(v)) for k, v in metrics.items()}
    path.write_text(json.dumps(clean, indent=2) + "\n")
    return path


# ------------------------------------------------------------------ units (of the CSV columns and the figures)

_COLUMN_UNITS = {           # exact names (planar and spatial record columns; FMI unit spelling)
    "t": "s", "f_normal": "N", "kinetic_energy": "J", "x": "m", "v": "m/s", "force_error": "N",
    "x_des": "m", "v_des": "m/s", "a_des": "m/s2", "f_des": "N", "qd_norm": "rad/s", "nullspace_J": "rad/s",
    "nullspace_MAl": "rad/s", "nullspace_JM": "rad/s", "position_error": "m", "orientation_error": "rad",
    "saturated": "1", "damping_active": "1", "damping_factor": "1",
}
_COLUMN_PREFIXES = (        # (prefix, unit), first match wins
    ("theta_dot[", "rad/s"), ("theta[", "rad"), ("tau_cmd[", "N.m"), ("tau[", "N.m"), ("ee_", "m"),
    ("base_force_", "N"), ("base_moment_", "N.m"), ("F_B_force_", "N"), ("F_B_moment_", "N.m"), ("F_B_", "N"),
    ("cond_", "1"), ("p_des_", "m"), ("v_des_", "m/s"), ("a_des_", "m/s2"),
)


def column_unit(name: str) -> str | None:
    """The unit of a record column (planar ``record_columns``, spatial ``spatial_study.record_columns``); None
    for a column this table does not know."""
    if name in _COLUMN_UNITS:
        return _COLUMN_UNITS[name]
    for prefix, unit in _COLUMN_PREFIXES:
        if name.startswith(prefix):
            return unit
    return None


_FIGURE_UNITS = {
    # planar (compute_metrics, nullspace_metrics)
    "peak_qd_norm": "rad/s", "peak_qd_time": "s", "residual_qd_norm": "rad/s", "half_cycle_qd_norm": "rad/s",
    "max_tangential_error": "m", "max_force_error": "N", "max_force_error_after_1s": "N",
    "max_cond_mobility": "1", "max_cond_coupling": "1", "kinetic_energy_half_cycle": "J",
    "max_kinetic_energy": "J", "max_abs_tau": "N.m", "nullspace_qd_0": "rad/s", "nullspace_qd_1s": "rad/s",
    "nullspace_qd_end": "rad/s", "nullspace_decay_rate": "1/s", "max_ee_error": "m", "final_ee_error": "m",
    # spatial (spatial_study.compute_metrics)
    "max_position_error": "m", "max_orientation_error": "rad", "final_drift": "rad", "max_tau_ratio": "1",
    "max_qd_ratio": "1", "max_range_excess": "rad", "max_cond_position": "1", "finite": "1",
}
_FIGURE_PATTERNS = (("qd_norm_", "rad/s"), ("drift_", "rad"), ("kinetic_energy_", "J"))   # NAME_k per check time


def figure_unit(name: str) -> str | None:
    """The unit of a figure of NAME.json (planar or spatial); None for one this table does not know."""
    if name in _FIGURE_UNITS:
        return _FIGURE_UNITS[name]
    for prefix, unit in _FIGURE_PATTERNS:
        if name.startswith(prefix) and name[len(prefix):].isdigit():
            return unit
    return None


def write_meta(path, provenance: dict, columns=(), metrics=None) -> Path:
    """NAME.meta.json beside NAME.csv and NAME.json: ``provenance`` (scenario, engine, overrides, version, FMU GUIDs,
    date ...), ``columns`` (the unit of every CSV column, in CSV order) and ``units`` (of every figure of NAME.json).
    A sidecar, so the CSV stays a plain one-header table and NAME.json stays one number per figure."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"provenance": {k: _clean(v) for k, v in provenance.items()},
           "columns": {c: column_unit(c) for c in columns},
           "units": {k: figure_unit(k) for k in (metrics or {})}}
    path.write_text(json.dumps(doc, indent=2) + "\n")
    return path


def read_meta(path) -> dict:
    """The sidecar written by ``write_meta``."""
    return json.loads(Path(path).read_text())
