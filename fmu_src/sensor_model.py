"""A measurement-noise FMU between plant and controller: theta_dot[k] and f_meas with seeded Gaussian noise.

``rnsfmu_sensor`` passes its inputs ``theta_dot_in[k]``, ``f_in`` to its outputs ``theta_dot[k]``, ``f_meas`` and
adds ``noise.theta_dot_std`` x z and ``noise.f_std`` x z, z standard normal. The noise is a function of the
communication time t, the channel and ``noise.seed`` only (counter-based: no state, the same numbers whatever the
importer calls in between, Gauss-Seidel or Jacobi): two uniforms from a hash of (t, channel, seed), then
Box-Muller. Zero standard deviations pass the inputs through exactly.

The hash is the sine-fraction hash frac(sin(a) x 43758.5453) applied twice (a decorrelating second round); it is
a simulation noise source (mean 0, variance 1, no correlation between samples or channels at the tested
sizes, tests/test_sweep.py), not a cryptographic one.
"""
from __future__ import annotations

import math

import casadi as ca

from .models import algebraic_functions
from .spec import FmuSpec, Variable

SENSOR_FMU = "rnsfmu_sensor"
TIME_SCALE = 1.0e4          # 1/s: t enters the hash in units of 0.1 ms (distinct samples at any step >= 0.1 ms)


def _frac(x):
    return x - ca.floor(x)


def _hash(a):
    return _frac(ca.sin(a) * 43758.5453123)


def uniforms(t, channel, seed):
    """Two numbers in (0, 1) from (t, channel, seed) (CasADi expressions)."""
    k = ca.floor(t * TIME_SCALE + 0.5)                    # the sample's index on a 0.1 ms grid
    a = _hash(12.9898 * ca.fmod(k, 104729.0) + 78.233 * (channel + 1) + 0.7311 * seed + 0.113 * ca.floor(k / 104729.0))
    b = _hash(39.3468 * a + 11.135 * ca.fmod(k * 0.61803398875, 1.0) + 63.7264 * (channel + 1) + 0.3183 * seed)
    a2 = _hash(93.9898 * b + 47.233 * a + 1.618 * seed)
    eps = 1e-12
    return a2 * (1 - 2 * eps) + eps, b * (1 - 2 * eps) + eps


def gaussian(t, channel, seed):
    """A standard normal number of (t, channel, seed): Box-Muller on ``uniforms``."""
    u1, u2 = uniforms(t, channel, seed)
    return ca.sqrt(-2.0 * ca.log(u1)) * ca.cos(2.0 * math.pi * u2)


def noise_function(n: int) -> ca.Function:
    """(theta_dot_in[n], f_in, theta_dot_std, f_std, seed, t) -> (theta_dot[n], f_meas)."""
    qd, f = ca.SX.sym("theta_dot_in", n), ca.SX.sym("f_in")
    sq, sf, seed, t = ca.SX.sym("theta_dot_std"), ca.SX.sym("f_std"), ca.SX.sym("seed"), ca.SX.sym("t")
    out_qd = ca.vertcat(*[qd[k] + sq * gaussian(t, k, seed) for k in range(n)])
    out_f = f + sf * gaussian(t, n, seed)
    return ca.Function("sensor_noise", [qd, f, sq, sf, seed, t], [out_qd, out_f],
                       ["theta_dot_in", "f_in", "theta_dot_std", "f_std", "seed", "t"], ["theta_dot", "f_meas"])


def sensor_spec(n: int = 3, model_identifier: str = SENSOR_FMU) -> FmuSpec:
    """The sensor FMU of an n-joint arm."""
    params = [Variable("noise.theta_dot_std", 0.0, "rad/s", "standard deviation of the noise on theta_dot[k]",
                       variability="fixed", min=0.0),
              Variable("noise.f_std", 0.0, "N", "standard deviation of the noise on f_meas", variability="fixed",
                       min=0.0),
              Variable("noise.seed", 0.0, "1", "seed of the noise (any number; the same seed, the same noise)",
                       variability="fixed")]
    inputs = ([Variable(f"theta_dot_in[{k}]", 0.0, "rad/s", f"joint velocity, joint {k} (from the plant)")
               for k in range(1, n + 1)] + [Variable("f_in", 0.0, "N", "normal contact force (from the plant)")])
    outputs = ([Variable(f"theta_dot[{k}]", 0.0, "rad/s", f"measured joint velocity with noise, joint {k}")
                for k in range(1, n + 1)] + [Variable("f_meas", 0.0, "N", "measured normal force with noise")])
    u, p, t = ca.SX.sym("u", n + 1), ca.SX.sym("p", 3), ca.SX.sym("t")
    qd, f = noise_function(n)(u[:n], u[n], p[0], p[1], p[2], t)
    init, step, output = algebraic_functions("sensor", u, p, t, ca.vertcat(qd, f))
    return FmuSpec(model_identifier, "Measurement noise: theta_dot and f_meas plus seeded Gaussian noise "
                   "(counter-based, a function of time, channel and seed)", params, inputs, outputs, 0, init, step,
                   output)
