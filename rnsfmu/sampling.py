"""The sampling loop of every reference simulation (planar, spatial, flexible base) and its divergence check.

The time grid, the zero-order hold and the one-sample-delay rule are those of the planar reference simulation
(``rnsfmu.families.planar.study``, whose docstring states them): N + 1 samples t_k = k T, one casadi Function per
sample interval, a Python loop over the samples. A run is unstable when a row or the next state holds NaN/Inf,
|theta_dot| (2-norm) exceeds ``MAX_QD`` or max|tau_cmd| exceeds ``MAX_TAU``: ``UnstableRun`` is raised, naming the
time and the quantity, carrying the rows up to and including the offending sample (``.table``).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .metrics import Table
from .progress import Progress


MAX_QD = 1.0e3      # rad/s


MAX_TAU = 1.0e7     # N m


class UnstableRun(RuntimeError):
    """The run diverged; ``.time``, ``.quantity`` and the partial ``.table`` say where and how."""

    def __init__(self, message: str, time: float, quantity: str, table: Table | None = None):
        super().__init__(message)
        self.time, self.quantity, self.table = time, quantity, table


def sample_loop(s, columns: list[str], n: int, delay: bool, x0, sample, record=None, finish=None,
                progress: bool = True, label: str | None = None) -> Table:
    """The sampling loop of every reference simulation (planar, spatial, flexible base): the module docstring's
    time grid, zero-order hold and delay rule, N + 1 rows of ``columns``.

    ``sample(x, tau_prev, tau_cmd_prev, use_previous, t) -> (row, x_next, tau, tau_cmd)``: one sample interval
    (a family's ``sample_function`` with its scenario arguments bound); ``x0`` the plant state at t_0.
    ``record(data_k, row)`` writes the row into ``data_k`` (the table's row k, t already set; default: the
    columns after t); ``finish(data)`` completes the rows in place (the partial ones of an unstable run too).
    Raises ``UnstableRun`` (with the partial table) when the run diverges.
    """
    N, T = s.n_samples, s.sampling_period
    data = np.full((N + 1, len(columns)), np.nan)
    x = x0
    tau_prev = ca.DM.zeros(n)          # the torque applied over [t_{k-1}, t_k]; zero before t_0
    tau_cmd_prev = ca.DM.zeros(n)
    i_qd = slice(1 + n, 1 + 2 * n)
    i_cmd = columns.index("tau_cmd[1]")
    with Progress(N + 1, label=label or s.name, enabled=progress) as bar:
        for k in range(N + 1):
            t = k * T
            use_prev = 1.0 if (delay and k > 0) else 0.0
            row, x_next, tau, tau_cmd = sample(x, tau_prev, tau_cmd_prev, use_prev, t)
            data[k, 0] = t
            if record is None:
                data[k, 1:] = np.asarray(row).ravel()
            else:
                record(data[k], row)
            reason = _instability(data[k], columns, i_qd, i_cmd, n, np.asarray(x_next).ravel() if k < N else None)
            if reason is not None:
                part = data[:k + 1].copy()
                if finish is not None:
                    finish(part)
                raise UnstableRun(f"{s.name}: unstable run at t = {t:.4f} s: {reason}", t, reason,
                                  Table(columns, part))
            x, tau_prev, tau_cmd_prev = x_next, tau, tau_cmd
            bar.update(k + 1)
    if finish is not None:
        finish(data)
    return Table(columns, data)


def _instability(row, columns, i_qd, i_cmd, n, x_next):
    if not np.all(np.isfinite(row)):
        bad = [columns[i] for i in np.flatnonzero(~np.isfinite(row))]
        return f"non-finite {', '.join(bad[:4])}{' ...' if len(bad) > 4 else ''}"
    qd = float(np.linalg.norm(row[i_qd]))
    if qd > MAX_QD:
        return f"|theta_dot| = {qd:.4g} rad/s > {MAX_QD:g}"
    tau = float(np.max(np.abs(row[i_cmd:i_cmd + n])))
    if tau > MAX_TAU:
        return f"|tau| = {tau:.4g} N m > {MAX_TAU:g}"
    if x_next is not None and not np.all(np.isfinite(x_next)):
        return "non-finite plant state after the sample interval"
    return None
