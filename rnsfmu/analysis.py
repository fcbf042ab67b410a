"""Linear analysis of the sampled closed loop (issue 7): step-map Jacobians, modes, stability maps.

The sampled loop
----------------
One sampling period T of the reference simulation (``refsim``) maps the loop state z_k to
z_{k+1}: the controller is evaluated on the plant's outputs at t_k, its torque is held
(zero-order hold) and the plant takes ``n_sub = ceil(T / h_max - 1e-9)`` classical RK4
substeps of h = T / n_sub (the rule of the plant FMU; for the scenarios' 1 ms / 0.1 ms it is
refsim's 10 x 0.1 ms). The loop state holds what the sample needs from the past:

* x_k = [theta_k; theta_dot_k] always;
* bf_k, the plant's measured base force under the previous torque, when the RNS-C law uses
  it (``fb_mode`` = 1, "delayed"); with the default "consistent" F_B and for OS-C the law
  ignores its ``base_force`` input, which is then held at zero;
* u_k = tau_cmd_{k-1}, the held torque, with the one-sample delay (Jacobi).

    tau_cmd_k = law(theta_k, theta_dot_k, f_normal(x_k), r_k, bf_k)     (r = x_des, v_des, a_des, f_des)
    applied   = u_k (delay) or tau_cmd_k (no delay)
    x_{k+1}   = RK4^n_sub(x_k, applied),   bf_{k+1} = base_force(x_{k+1}, applied),   u_{k+1} = tau_cmd_k

``step_map`` builds this as ONE casadi Function (the substeps are calls of the plant's
``rk4``), with its exact (AD) Jacobians A = dz_{k+1}/dz_k, B = dz_{k+1}/dr_k and the output
y_k = [x (arc length), f_normal] with C = dy/dz (D = 0). At t_0 refsim applies tau_cmd_0
even with the delay; the rest state has tau_cmd_0 = 0 = u_0, so the delayed map holds there.

Modes
-----
Each eigenvector's [d theta; d theta_dot] part is written in the basis
[J^+ t, J^+ u, n] (tangent, normal, self-motion; n the unit vector of null(J)) at the
linearisation point, position and T * velocity weighted alike; the held torque / base force
parts are mapped to joint displacements T^2 M^-1 (.) and count as "held". The label is the
class of largest weight (not an eigenvalue sort). Continuous equivalents: s = ln(lambda) / T,
omega_n = |s|, zeta = -Re(s) / |s|.

Stability maps
--------------
At the rest state (theta0, theta_dot = 0, references at t = 0, an equilibrium; checked)
the self-motion subspace S = span{[n; 0], [0; n]} is invariant: without a null-space term
its 2x2 restriction is the Jordan block [[1, T], [0, 1]] (eigenvalue 1, algebraic multiplicity
2, geometric 1: a free self-motion position and velocity); with the damping it has the
eigenvalues 1 and 1 - k_null T (~ exp(-k_null T)). Those modes are marginal by construction
and are not "the loop". The loop is called stable when the spectral radius of A on the
quotient by S (the task-space and held modes) is < 1 and S's eigenvalues do not exceed
1 + 1e-9. Limits are found by bisection of log10 of the parameter after a coarse log grid
(which also detects a non-monotone stable set); the resolution is a relative bracket width
of ``RESOLUTION`` (0.5 %). The contact damping D stays at the scenario's value (5e2 N s/m)
while K varies (``damping="fixed"``, default); ``damping="ratio"`` scales D with sqrt(K)
(constant contact damping ratio).
"""
from __future__ import annotations

import functools
import math
import sys
import textwrap
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from .controller.trajectory import build_trajectory
from .families.planar import study as refsim
from .families.planar.study import controller_function
from .family import get as get_family
from .scenarios import Scenario, load_scenario, plant_system, scenario_family
from .scenarios import parse_assignment

H_MAX = 1.0e-4                      # s, largest RK4 substep (refsim's and the plant FMU's default)
STIFFNESS_RANGE = (1.0e3, 1.0e7)    # N/m
PERIOD_RANGE = (0.5e-3, 10.0e-3)    # s
RESOLUTION = 0.005                  # relative width of the final bisection bracket
NULL_TOL = 1e-9                     # self-motion eigenvalues may reach 1 + NULL_TOL
CLASSES = ("tangent", "normal", "null", "held")


class AnalysisError(ValueError):
    """A request the linear analysis cannot answer with a trustworthy number (the message says why)."""


# ------------------------------------------------------------------ the loop structure

@dataclass(frozen=True)
class LoopStructure:
    kind: str                 # "rns" | "os"
    delay: bool               # one-sample delay (held torque in the state)
    fb_delayed: bool          # RNS-C with fb_mode = 1: measured base force in the state
    n: int = 3

    @property
    def names(self) -> list[str]:
        n = self.n
        out = [f"theta[{i}]" for i in range(1, n + 1)] + [f"theta_dot[{i}]" for i in range(1, n + 1)]
        if self.fb_delayed:
            out += ["base_force_x", "base_force_z"]
        if self.delay:
            out += [f"u_held[{i}]" for i in range(1, n + 1)]
        return out

    @property
    def nz(self) -> int:
        return len(self.names)

    def slices(self):
        n, i = self.n, 2 * self.n
        bf = slice(i, i + 2) if self.fb_delayed else None
        i += 2 if self.fb_delayed else 0
        u = slice(i, i + n) if self.delay else None
        return bf, u


def loop_structure(scenario: Scenario, delay: bool | None = None) -> LoopStructure:
    delay = scenario.delay if delay is None else bool(delay)
    fb_delayed = scenario.controller == "rns" and round(scenario.value("controller.fb_mode")) == 1
    return LoopStructure(scenario.controller, delay, fb_delayed, len(scenario.theta0))


def substeps(period: float, h_max: float = H_MAX) -> tuple[int, float]:
    """(n_sub, h): the plant FMU's rule n = ceil(T / h_max - 1e-9), h = T / n."""
    if not (period > 0 and math.isfinite(period)):
        raise AnalysisError(f"sampling period must be a positive number, got {period!r}")
    n_sub = max(1, math.ceil(period / h_max - 1e-9))
    return n_sub, period / n_sub


REF_NAMES = ["x_des", "v_des", "a_des", "f_des"]
OUT_NAMES = ["x", "f_normal"]


@functools.lru_cache(maxsize=None)
def step_map(kind: str, n_sub: int, delay: bool, fb_delayed: bool, arm: str = "paper3r",
             expand: bool = False) -> ca.Function:
    """phi(z, r, q, c, h) -> z_next, A, B, y, C, tau_cmd: one sampling period of the loop, exact AD Jacobians.

    MX graph of calls (fast to build for any n_sub); ``expand=True`` gives the SX form (about 1.4x
    faster to evaluate, used along paths).
    """
    if expand:
        return step_map(kind, n_sub, delay, fb_delayed, arm).expand()
    plant = plant_system(arm)
    n, F = plant.n, plant.functions()
    law = controller_function(kind, arm)
    st = LoopStructure(kind, delay, fb_delayed, n)
    z, r = ca.MX.sym("z", st.nz), ca.MX.sym("r", 4)
    q, c, h = ca.MX.sym("q", plant.nq), ca.MX.sym("c", law.size1_in("c")), ca.MX.sym("h")
    sl_bf, sl_u = st.slices()
    x = z[:2 * n]
    bf = z[sl_bf] if fb_delayed else ca.MX.zeros(2)
    meas = F["outputs"].call({"x": x, "tau": ca.MX.zeros(n), "q": q})   # f_normal depends on x only
    co = law.call({"theta": x[:n], "theta_dot": x[n:], "f_meas": meas["f_normal"], "x_des": r[0], "v_des": r[1],
                   "a_des": r[2], "f_des": r[3], "base_force": bf, "c": c, "p": q[:plant.arm.np]})
    tau_cmd = co["tau"]
    applied = z[sl_u] if delay else tau_cmd
    x_next = x
    for _ in range(int(n_sub)):
        x_next = F["rk4"](x_next, applied, q, h)
    parts = [x_next]
    if fb_delayed:
        parts.append(F["outputs"].call({"x": x_next, "tau": applied, "q": q})["base_force"])
    if delay:
        parts.append(tau_cmd)
    z_next = ca.vertcat(*parts)
    y = ca.vertcat(co["x"], meas["f_normal"])
    return ca.Function(f"loop_step_{kind}_{n_sub}_{int(delay)}{int(fb_delayed)}", [z, r, q, c, h],
                       [z_next, ca.jacobian(z_next, z), ca.jacobian(z_next, r), y, ca.jacobian(y, z), tau_cmd],
                       ["z", "r", "q", "c", "h"], ["z_next", "A", "B", "y", "C", "tau_cmd"])


@functools.lru_cache(maxsize=None)
def geometry_function(arm: str = "paper3r") -> ca.Function:
    """geometry(theta, q) -> J (2xn), M (nxn), pos (2): for the mode basis."""
    plant = plant_system(arm)
    n = plant.n
    th, q = ca.SX.sym("theta", n), ca.SX.sym("q", plant.nq)
    p = q[:plant.arm.np]
    kin = plant.arm.kinematics(th, p)
    J = kin.J6[plant.plane, :]
    return ca.Function("geometry", [th, q], [J, plant.arm.mass_matrix(th, p, kin), kin.p_ee[plant.plane]],
                       ["theta", "q"], ["J", "M", "pos"])


# ------------------------------------------------------------------ one linearisation

@dataclass
class Linearisation:
    """The sampled loop linearised at one sample: dz_{k+1} = A dz_k + B dr_k, dy_k = C dz_k."""

    t: float
    z: np.ndarray
    r: np.ndarray
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    z_next: np.ndarray
    period: float
    structure: LoopStructure
    basis: dict = field(repr=False)               # J, M, M_e, t, u, N, n at theta_k (``_mode_basis``)

    @property
    def D(self) -> np.ndarray:
        return np.zeros((self.C.shape[0], self.B.shape[1]))

    def ss(self):
        """The discrete-time python-control model (inputs x_des, v_des, a_des, f_des; outputs x, f_normal)."""
        import control
        return control.ss(self.A, self.B, self.C, self.D, self.period, inputs=REF_NAMES, outputs=OUT_NAMES,
                          states=self.structure.names)

    def modes(self) -> list["Mode"]:
        return classify_modes(self)

    def null_subspace(self) -> np.ndarray:
        """Orthonormal basis of S = span{[n; 0], [0; n]} in z (nz x 2)."""
        nvec = self.basis["n"]
        n, nz = self.structure.n, self.structure.nz
        S = np.zeros((nz, 2))
        S[:n, 0] = nvec
        S[n:2 * n, 1] = nvec
        return S


@dataclass(frozen=True)
class Mode:
    eigenvalue: complex
    label: str                 # tangent | normal | null | held
    weights: dict              # class -> share of the eigenvector (sums to 1)
    omega_n: float             # rad/s, |ln(lambda)| / T (nan for lambda = 0)
    zeta: float

    @property
    def modulus(self) -> float:
        return abs(self.eigenvalue)


def _mode_basis(theta, q, arm, centre, convex) -> dict:
    """J, M, M^-1, M_e, t, u, the M-orthogonal null projector N and the unit null vector n at theta."""
    J, M, pos = (np.array(v) for v in geometry_function(arm)(theta, q))
    pos = pos.ravel()
    rel = pos - centre
    rho = np.linalg.norm(rel)
    if not (rho > 1e-12):
        raise AnalysisError("the EE is at the surface centre: the task frame is undefined")
    u = rel / rho
    s = 1 - 2 * float(convex)
    t = s * np.array([-u[1], u[0]])
    sv = np.linalg.svd(J, compute_uv=False) if np.all(np.isfinite(J)) else np.array([np.nan, np.nan])
    if not np.all(np.isfinite(sv)) or sv[-1] < 1e-9 * max(sv[0], 1e-300):
        raise AnalysisError(f"singular Jacobian at theta = {np.round(theta, 6).tolist()} "
                            f"(singular values {sv.tolist()}): no task/self-motion split")
    Minv = np.linalg.inv(M)
    Me = np.linalg.inv(J @ Minv @ J.T)
    N = np.eye(J.shape[1]) - Minv @ J.T @ Me @ J
    nvec = np.linalg.svd(J)[2][-1]
    return {"J": J, "M": M, "Minv": Minv, "Me": Me, "t": t, "u": u, "N": N, "n": nvec}


def _check_finite(what, t, arrays):
    for name, a in arrays.items():
        if not np.all(np.isfinite(a)):
            raise AnalysisError(f"{what} at t = {t:.4f} s: non-finite {name} (singular linearisation: "
                                "e.g. a singular mobility tensor J M^-1 J^T or M_Al M_Al^T)")


def linearize(scenario: Scenario, z, r, t: float = 0.0, delay: bool | None = None, period: float | None = None,
              q: np.ndarray | None = None) -> Linearisation:
    """The loop's step map linearised at loop state ``z`` and references ``r`` (exact casadi AD).

    ``period`` overrides the sampling period (substeps by the FMU rule), ``q`` the plant parameters.
    Raises ``AnalysisError`` when the Jacobians are not finite or the arm is at a singularity.
    """
    st = loop_structure(scenario, delay)
    T = scenario.sampling_period if period is None else float(period)
    n_sub, h = substeps(T, scenario.substep if period is None else H_MAX)
    z = np.asarray(z, dtype=float).ravel()
    if z.size != st.nz:
        raise AnalysisError(f"loop state needs {st.nz} entries ({', '.join(st.names)}), got {z.size}")
    q = np.asarray(scenario.q if q is None else q, dtype=float)
    fn = step_map(st.kind, n_sub, st.delay, st.fb_delayed, scenario.arm)
    z_next, A, B, _, C, _ = (np.array(v) for v in fn(z, np.asarray(r, float), q, np.asarray(scenario.c), h))
    _check_finite("linearisation", t, {"A": A, "B": B, "C": C, "z_next": z_next})
    basis = _mode_basis(z[:st.n], q, scenario.arm, _centre(scenario, q), scenario.value("controller.surface.convex"))
    return Linearisation(t, z, np.asarray(r, float), A, B, C, z_next.ravel(), T, st, basis)


def _centre(scenario, q):
    names = list(scenario.plant_names)
    return np.array([q[names.index("surface.centre_x")], q[names.index("surface.centre_z")]])


def classify_modes(lin: Linearisation) -> list[Mode]:
    """Eigenvalues of A with labels from their eigenvectors' projections (module docstring)."""
    st, T = lin.structure, lin.period
    n = st.n
    lam, V = np.linalg.eig(lin.A)
    sl_bf, sl_u = st.slices()
    G = lin.basis                       # J, M, M_e, t, u, N (M-orthogonal null projector)
    modes = []
    for j in range(lam.size):
        v = V[:, j]
        w = np.zeros(4)
        for part in (v[:n], T * v[n:2 * n]):
            w += _joint_weights(part, G)
        if sl_u is not None:
            w[3] += _energy(T ** 2 * (G["Minv"] @ v[sl_u]), G["M"])
        if sl_bf is not None:           # a base force acts like an EE force: its displacement in one period
            w[3] += _energy(T ** 2 * (G["Minv"] @ G["J"].T @ v[sl_bf]), G["M"])
        total = w.sum()
        w = w / total if total > 0 else w
        mu = complex(lam[j])
        if abs(mu) > 0:
            s = np.log(mu) / T
            wn, zeta = abs(s), (-s.real / abs(s) if abs(s) > 0 else 1.0)
        else:
            wn, zeta = math.inf, 1.0
        modes.append(Mode(mu, CLASSES[int(np.argmax(w))], dict(zip(CLASSES, map(float, w))), float(wn), float(zeta)))
    return modes


def _energy(y, M) -> float:
    return float(np.real(np.conj(y) @ M @ y))


def _joint_weights(d, G) -> np.ndarray:
    """Kinetic-energy-metric shares of a joint vector d: [tangent, normal, self-motion, 0].

    d = J_M# J d + N d (M-orthogonal); the task part's energy (J d)^H M_e (J d) is split between t
    and u in proportion to |t.Jd|^2 t^T M_e t and |u.Jd|^2 u^T M_e u.
    """
    e = G["J"] @ d
    task = float(np.real(np.conj(e) @ G["Me"] @ e))
    a, b = G["t"] @ e, G["u"] @ e
    wa, wb = abs(a) ** 2 * (G["t"] @ G["Me"] @ G["t"]), abs(b) ** 2 * (G["u"] @ G["Me"] @ G["u"])
    sa = wa / (wa + wb) if wa + wb > 0 else 0.5
    return np.array([task * sa, task * (1 - sa), _energy(G["N"] @ d, G["M"]), 0.0])


def mode_of(modes: list[Mode], label: str) -> Mode:
    """The mode of class ``label`` with the largest weight in it (Im >= 0 of a complex pair)."""
    cands = [m for m in modes if m.label == label and m.eigenvalue.imag >= -1e-14]
    if not cands:
        raise AnalysisError(f"no {label} mode among {[(m.label, m.eigenvalue) for m in modes]}")
    return max(cands, key=lambda m: m.weights[label])


# ------------------------------------------------------------------ the rest state

def rest_state(scenario: Scenario, delay: bool | None = None, q=None) -> tuple[np.ndarray, np.ndarray]:
    """(z, r) at the rest state: theta0, theta_dot = 0, references at t = 0, zero held torque."""
    st = loop_structure(scenario, delay)
    n = st.n
    r = np.array([float(v) for v in build_trajectory(scenario.n_waypoints)(0.0, np.asarray(scenario.w))])
    x = np.concatenate([scenario.theta0, np.zeros(n)])
    parts = [x]
    if st.fb_delayed:
        F = plant_system(scenario.arm).functions()
        out = F["outputs"](x, np.zeros(n), np.asarray(scenario.q if q is None else q))
        parts.append(np.array(out[6]).ravel())
    if st.delay:
        parts.append(np.zeros(n))
    return np.concatenate(parts), r


def linearize_rest(scenario: Scenario, delay: bool | None = None, period: float | None = None,
                   stiffness: float | None = None, damping: str = "fixed", check_equilibrium: bool = True):
    """The linearisation at the rest state, with optional stiffness / period (the maps' points)."""
    q = plant_vector(scenario, stiffness, damping)
    z, r = rest_state(scenario, delay, q)
    lin = linearize(scenario, z, r, 0.0, delay, period, q)
    if check_equilibrium:
        drift = np.abs(lin.z_next - z).max()
        if drift > 1e-9 * max(1.0, np.abs(z).max()):
            raise AnalysisError(f"{scenario.name}: the rest state is not an equilibrium of the loop "
                                f"(|z_next - z| = {drift:.3g}); the stability map needs one")
    return lin


def plant_vector(scenario: Scenario, stiffness=None, damping="fixed") -> np.ndarray:
    q = np.array(scenario.q, dtype=float)
    if stiffness is None:
        return q
    names = list(scenario.plant_names)
    iK, iD = names.index("surface.stiffness"), names.index("surface.damping")
    K0, D0 = q[iK], q[iD]
    if not (stiffness > 0 and math.isfinite(stiffness)):
        raise AnalysisError(f"contact stiffness must be positive, got {stiffness!r}")
    q[iK] = stiffness
    if damping == "ratio":
        q[iD] = D0 * math.sqrt(stiffness / K0)
    elif damping != "fixed":
        raise AnalysisError(f"damping must be 'fixed' or 'ratio', got {damping!r}")
    return q


MARGINAL_TOL = 1e-6     # |lambda - 1| of the free self-motion modes (a perturbed Jordan block splits ~ sqrt(eps))


def marginal_modes(modes: list[Mode]) -> list[Mode]:
    """The free self-motion modes: labelled null with |lambda - 1| < MARGINAL_TOL."""
    return [m for m in modes if m.label == "null" and abs(m.eigenvalue - 1) < MARGINAL_TOL]


def is_stable(lin: Linearisation) -> tuple[bool, float, int]:
    """(stable, spectral radius without the free self-motion modes, number of those modes).

    The free self-motion modes (eigenvalue 1: the self-motion position, and without a null-space
    term also its velocity) are marginal by construction and excluded; every other mode must be
    inside the unit circle.
    """
    modes = lin.modes()
    free = marginal_modes(modes)
    rest = [m for m in modes if not any(m is f for f in free)]
    rho = max((m.modulus for m in rest), default=0.0)
    return bool(rho < 1.0), float(rho), len(free)


def self_motion_block(lin: Linearisation) -> np.ndarray:
    """S^T A S: the 2x2 restriction of A to the self-motion subspace S (position, velocity along n)."""
    S = lin.null_subspace()
    return S.T @ lin.A @ S


def _zoh_loop(Phi, Gam, Kfb, delay):
    """Closed loop of a held-input 2-state model: u_k = -Kfb x_k (or u_{k+1} = -Kfb x_k with the delay)."""
    if not delay:
        return Phi - Gam @ Kfb
    return np.block([[Phi, Gam], [-Kfb, np.zeros((1, 1))]])


def expected_rest_modes(scenario: Scenario, period: float | None = None, stiffness=None, damping="fixed",
                        delay: bool | None = None) -> dict:
    """Predictions of the rest-state modes from 1-DOF models (the design's derivation).

    * tangent: the ZOH double integrator x'' = alpha_k, alpha = -kp x - kd v (RK4 is exact for constant
      acceleration): A_t = [[1 - kp T^2/2, T - kd T^2/2], [-kp T, 1 - kd T]]; its continuous limit
      s^2 + kd s + kp (10 rad/s, 0.5);
    * normal: delta'' = m (f_ref,k - K delta - D delta'), m = u^T J M^-1 J^T u the EE mobility along the
      normal, f_ref,k = -kf (K delta_k + D delta'_k) held: A_n = e^{A_c T} + Gamma (-kf [K D]); its
      continuous limit s^2 + m (1 + kf) D s + m (1 + kf) K;
    * self-motion: 1 (position) and 1 - k_null T (velocity; = exp(-k_null T) to O((k_null T)^2)).

    With the one-sample delay the held input is a third state of each 1-DOF loop (u_{k+1} = -K x_k).
    """
    delay = scenario.delay if delay is None else bool(delay)
    from scipy.linalg import expm
    T = scenario.sampling_period if period is None else float(period)
    q = plant_vector(scenario, stiffness, damping)
    names = list(scenario.plant_names)
    K, D = q[names.index("surface.stiffness")], q[names.index("surface.damping")]
    kp, kd, kf, kn = (scenario.value(f"controller.{k}") for k in ("kp", "kd", "kf", "k_null"))
    At = _zoh_loop(np.array([[1.0, T], [0.0, 1.0]]), np.array([[T ** 2 / 2], [T]]), np.array([[kp, kd]]), delay)
    J, M, pos = (np.array(v) for v in geometry_function(scenario.arm)(scenario.theta0, q))
    u = (pos.ravel() - _centre(scenario, q))
    u /= np.linalg.norm(u)
    m = float(u @ J @ np.linalg.solve(M, J.T) @ u)
    Ac = np.array([[0.0, 1.0], [-m * K, -m * D]])
    Bc = np.array([[0.0], [m]])
    E = expm(np.block([[Ac, Bc], [np.zeros((1, 3))]]) * T)
    An = _zoh_loop(E[:2, :2], E[:2, 2:], kf * np.array([[K, D]]), delay)
    wn_c, wn_f = math.sqrt(kp), math.sqrt(m * (1 + kf) * K)
    return {"tangent": np.linalg.eigvals(At), "normal": np.linalg.eigvals(An),
            "null": np.array([1.0, 1.0 - kn * T]), "null_exp": math.exp(-kn * T),
            "tangent_continuous": (wn_c, kd / (2 * wn_c)),
            "normal_continuous": (wn_f, m * (1 + kf) * D / (2 * wn_f)), "normal_mobility": m}


# ------------------------------------------------------------------ stability limits

@dataclass(frozen=True)
class Limit:
    """The largest stable value of ``quantity`` in ``range`` (bisection on log10, relative ``resolution``).

    ``status``: "limit" (value = the largest value verified stable, the loop is unstable at
    value * (1 + resolution)); "stable over the range" (value = nan, stable even at range[1]);
    "unstable over the range" (value = nan, unstable at range[0]); "non-monotone" (the coarse grid
    found stable points beyond the first unstable one; value = the first transition).
    """
    quantity: str              # "stiffness" [N/m] | "period" [s]
    controller: str
    delay: bool
    value: float
    status: str
    bracket: tuple             # (last stable, first unstable)
    rho: tuple                 # spectral radius at the bracket ends
    range: tuple
    resolution: float
    fixed: dict                # the other parameter's value, the damping rule

    def text(self) -> str:
        unit, scale, fmt = ("N/m", 1.0, "{:.4g}") if self.quantity == "stiffness" else ("ms", 1e3, "{:.4g}")
        if self.status == "stable over the range":
            return f"> {fmt.format(self.range[1] * scale)} {unit} (stable over the range)"
        if self.status == "unstable over the range":
            return f"< {fmt.format(self.range[0] * scale)} {unit} (unstable over the range)"
        tail = " (non-monotone!)" if self.status == "non-monotone" else ""
        return f"{fmt.format(self.value * scale)} {unit}{tail}"


def _check_range(quantity, rng):
    full = STIFFNESS_RANGE if quantity == "stiffness" else PERIOD_RANGE
    lo, hi = (float(v) for v in rng)
    if not (full[0] * (1 - 1e-12) <= lo < hi <= full[1] * (1 + 1e-12)):
        unit = "N/m" if quantity == "stiffness" else "s"
        raise AnalysisError(f"{quantity} range {rng!r} is outside the map's range {full[0]:g} .. {full[1]:g} {unit}")
    return lo, hi


def stable_at(scenario: Scenario, stiffness=None, period=None, delay=None, damping="fixed") -> tuple[bool, float]:
    """(stable, spectral radius without the free self-motion modes) at the rest state; checked ranges."""
    if stiffness is not None:
        _check_range("stiffness", (stiffness, stiffness * (1 + 1e-13)) if stiffness < STIFFNESS_RANGE[1]
                     else (stiffness * (1 - 1e-13), stiffness))
    if period is not None:
        _check_range("period", (period, period * (1 + 1e-13)) if period < PERIOD_RANGE[1]
                     else (period * (1 - 1e-13), period))
    lin = linearize_rest(scenario, delay=delay, period=period, stiffness=stiffness, damping=damping)
    ok, rho, _ = is_stable(lin)
    return ok, rho


def stability_limit(scenario: Scenario, quantity: str = "stiffness", delay: bool | None = None, range=None,
                    resolution: float = RESOLUTION, damping: str = "fixed", grid: int = 9, period=None,
                    stiffness=None) -> Limit:
    """The largest contact stiffness (at ``period``) or sampling period (at ``stiffness``) keeping the rest state stable."""
    if quantity not in ("stiffness", "period"):
        raise AnalysisError(f"quantity must be 'stiffness' or 'period', got {quantity!r}")
    if not (0 < resolution < 1):
        raise AnalysisError(f"resolution must be in (0, 1), got {resolution!r}")
    delay = scenario.delay if delay is None else bool(delay)
    lo, hi = _check_range(quantity, range or (STIFFNESS_RANGE if quantity == "stiffness" else PERIOD_RANGE))
    if quantity == "stiffness":
        def test(v):
            return stable_at(scenario, stiffness=v, period=period, delay=delay, damping=damping)
        fixed = {"period": scenario.sampling_period if period is None else period, "damping": damping}
    else:
        def test(v):
            return stable_at(scenario, stiffness=stiffness, period=v, delay=delay, damping=damping)
        fixed = {"stiffness": scenario.value("plant.surface.stiffness") if stiffness is None else stiffness,
                 "damping": damping}
    pts = np.logspace(math.log10(lo), math.log10(hi), max(int(grid), 2))
    res = [test(v) for v in pts]
    flags = [ok for ok, _ in res]
    common = dict(quantity=quantity, controller=scenario.controller, delay=delay, range=(lo, hi),
                  resolution=resolution, fixed=fixed)
    if all(flags):
        return Limit(value=math.nan, status="stable over the range", bracket=(hi, math.nan),
                     rho=(res[-1][1], math.nan), **common)
    first = flags.index(False)
    if first == 0:
        return Limit(value=math.nan, status="unstable over the range", bracket=(math.nan, lo),
                     rho=(math.nan, res[0][1]), **common)
    status = "non-monotone" if any(flags[first:]) else "limit"
    a, b = pts[first - 1], pts[first]
    ra, rb = res[first - 1][1], res[first][1]
    while b / a - 1 > resolution:
        m = math.sqrt(a * b)
        ok, rho = test(m)
        if ok:
            a, ra = m, rho
        else:
            b, rb = m, rho
    return Limit(value=float(a), status=status, bracket=(float(a), float(b)), rho=(ra, rb), **common)


# ------------------------------------------------------------------ along the path

@dataclass
class PathAnalysis:
    """The loop linearised at every sample of a scenario's nominal (reference-simulation) path."""

    scenario: Scenario
    structure: LoopStructure
    t: np.ndarray              # (N+1,)
    Z: np.ndarray              # (N+1, nz) nominal loop states
    R: np.ndarray              # (N+1, 4) references
    A: np.ndarray              # (N+1, nz, nz); NaN at gaps
    B: np.ndarray              # (N+1, nz, 4)
    C: np.ndarray              # (N+1, 2, nz)
    gaps: list                 # [(k, reason)] samples whose linearisation is singular (NaN rows)
    table: object              # the reference simulation's Table

    @property
    def period(self) -> float:
        return self.scenario.sampling_period

    def index(self, t: float) -> int:
        return int(np.clip(round(t / self.period), 0, len(self.t) - 1))

    def at(self, k: int) -> Linearisation:
        if any(g == k for g, _ in self.gaps):
            raise AnalysisError(f"{self.scenario.name}: no linearisation at t = {self.t[k]:.4f} s "
                                f"({dict(self.gaps)[k]})")
        s = self.scenario
        basis = _mode_basis(self.Z[k, :self.structure.n], np.asarray(s.q), s.arm, _centre(s, np.asarray(s.q)),
                            s.value("controller.surface.convex"))
        z_next = self.Z[k + 1] if k + 1 < len(self.t) else np.full(self.structure.nz, np.nan)
        return Linearisation(float(self.t[k]), self.Z[k], self.R[k], self.A[k], self.B[k], self.C[k], z_next,
                             self.period, self.structure, basis)


def nominal_path(scenario: Scenario, delay: bool | None = None):
    """(table, Z, R) of the reference simulation: the loop states z_k and references r_k at every sample."""
    st = loop_structure(scenario, delay)
    table = refsim.simulate(scenario, delay=st.delay, progress=False)
    n = st.n
    parts = [table.group("theta"), table.group("theta_dot")]
    if st.fb_delayed:
        parts.append(np.column_stack([table["base_force_x"], table["base_force_z"]]))
    if st.delay:
        parts.append(table.group("tau"))    # the torque applied over [t_k, t_k+1] = tau_cmd_{k-1} (k >= 1)
    Z = np.column_stack(parts)
    R = np.column_stack([table[c] for c in REF_NAMES])
    assert Z.shape[1] == st.nz and table.group("theta").shape[1] == n
    return table, Z, R


def linearize_path(scenario: Scenario, delay: bool | None = None, on_singular: str = "gap") -> PathAnalysis:
    """Linearise at every sample of the nominal path. Singular samples: NaN and listed in ``gaps``
    (``on_singular="gap"``) or an ``AnalysisError`` (``"raise"``)."""
    if on_singular not in ("gap", "raise"):
        raise AnalysisError(f"on_singular must be 'gap' or 'raise', got {on_singular!r}")
    st = loop_structure(scenario, delay)
    table, Z, R = nominal_path(scenario, st.delay)
    n_sub, h = substeps(scenario.sampling_period, scenario.substep)
    fn = step_map(st.kind, n_sub, st.delay, st.fb_delayed, scenario.arm, expand=n_sub <= 20)
    q, c = np.asarray(scenario.q), np.asarray(scenario.c)
    N1 = Z.shape[0]
    A = np.full((N1, st.nz, st.nz), np.nan)
    B = np.full((N1, st.nz, 4), np.nan)
    C = np.full((N1, 2, st.nz), np.nan)
    gaps = []
    t = table["t"]
    for k in range(N1):
        z_next, Ak, Bk, _, Ck, _ = (np.array(v) for v in fn(Z[k], R[k], q, c, h))
        if k + 1 < N1 and not np.allclose(z_next.ravel(), Z[k + 1], rtol=1e-9, atol=1e-9):
            raise AnalysisError(f"{scenario.name}: the step map does not reproduce the reference simulation "
                                f"at t = {t[k]:.4f} s (max diff {np.abs(z_next.ravel() - Z[k + 1]).max():.3g})")
        bad = [nm for nm, a in (("A", Ak), ("B", Bk), ("C", Ck)) if not np.all(np.isfinite(a))]
        if bad:
            reason = f"non-finite {', '.join(bad)} (singular linearisation)"
            if on_singular == "raise":
                raise AnalysisError(f"{scenario.name}: at t = {t[k]:.4f} s: {reason}")
            gaps.append((k, reason))
            continue
        A[k], B[k], C[k] = Ak, Bk, Ck
    return PathAnalysis(scenario, st, t, Z, R, A, B, C, gaps, table)


def path_poles(path: PathAnalysis, stride: int = 1) -> dict:
    """Eigenvalues and labels along the path: {'t': (m,), 'poles': (m, nz) complex, 'labels': (m, nz) str,
    'null': (m, 2) the two modes of largest self-motion weight}; gaps give NaN rows."""
    ks = list(range(0, len(path.t), max(1, int(stride))))
    nz = path.structure.nz
    poles = np.full((len(ks), nz), np.nan, dtype=complex)
    labels = np.full((len(ks), nz), "", dtype=object)
    null = np.full((len(ks), 2), np.nan, dtype=complex)
    gap_k = {g for g, _ in path.gaps}
    for i, k in enumerate(ks):
        if k in gap_k:
            continue
        modes = path.at(k).modes()
        poles[i] = [m.eigenvalue for m in modes]
        labels[i] = [m.label for m in modes]
        top = sorted(modes, key=lambda m: -m.weights["null"])[:2]
        null[i] = [m.eigenvalue for m in top]
    return {"t": path.t[ks], "poles": poles, "labels": labels, "null": null}


def null_space_transfer(path: PathAnalysis) -> dict:
    """The self-motion part of the path's transition matrix and the amplitude sensitivity of the residual.

    * Phi = A_{N-1} ... A_0; P = S_N^T Phi S_0 (2x2, self-motion position / velocity along the unit
      null vector of J at the start and the end): how a self-motion perturbation at t_0 arrives at t_N;
    * the residual self-motion velocity s_N = n_N . theta_dot_N of the nominal path, and its
      derivative with respect to the log of the motion amplitude (x_des, v_des, a_des scaled
      together) from the linearisation, dz_{k+1} = A_k dz_k + B_k r_k^motion, dz_0 = 0; if the
      residual grows as amplitude^p, p = (ds_N / d ln a) / s_N (p = 2: a second-order effect).
    """
    if path.gaps:
        raise AnalysisError(f"{path.scenario.name}: the path has singular samples {[g for g, _ in path.gaps][:5]}; "
                            "no transition product across them")
    st = path.structure
    N = len(path.t) - 1
    n = st.n
    Phi = np.eye(st.nz)
    dz = np.zeros(st.nz)
    bmask = np.array([1.0, 1.0, 1.0, 0.0])
    for k in range(N):
        Phi = path.A[k] @ Phi
        dz = path.A[k] @ dz + path.B[k] @ (path.R[k] * bmask)
    S0, SN = path.at(0).null_subspace(), path.at(N).null_subspace()
    if SN[:n, 0] @ S0[:n, 0] < 0:
        SN = -SN
    P = SN.T @ Phi @ S0
    nN = SN[:n, 0]
    s_N = float(nN @ path.Z[N, n:2 * n])
    ds = float(nN @ dz[n:2 * n])
    moving = np.abs(path.R[:, :3]).max() > 0
    return {"P": P, "velocity_gain": float(P[1, 1]), "residual_null_velocity": s_N,
            "residual_qd_norm": float(np.linalg.norm(path.Z[N, n:2 * n])),
            "d_residual_d_log_amplitude": ds if moving else math.nan,
            "amplitude_exponent": ds / s_N if moving and abs(s_N) > 1e-12 else math.nan}


def null_eigen_excursion(poles: dict) -> dict:
    """How far the two self-motion eigenvalues leave the unit circle along the path (per sample, not a growth rate)."""
    mod = np.abs(poles["null"])
    hi, lo = np.nanmax(mod, axis=1) - 1.0, np.nanmin(mod, axis=1) - 1.0
    kmax, kmin = int(np.nanargmax(hi)), int(np.nanargmin(lo))
    return {"max_modulus_minus_1": float(hi[kmax]), "t_max": float(poles["t"][kmax]),
            "min_modulus_minus_1": float(lo[kmin]), "t_min": float(poles["t"][kmin]),
            "sum_log_modulus": float(np.nansum(np.log(mod)))}


# ------------------------------------------------------------------ the report: rnsfmu analyze

MAP_PERIODS = (0.5e-3, 0.75e-3, 1e-3, 1.5e-3, 2e-3, 3e-3, 5e-3, 7.5e-3, 10e-3)


def _mode_summary(lin: Linearisation) -> dict:
    modes = lin.modes()
    out = {}
    for label in ("tangent", "normal"):
        try:
            m = mode_of(modes, label)
            out[label] = {"eigenvalue": m.eigenvalue, "modulus": m.modulus, "omega_n": m.omega_n, "zeta": m.zeta}
        except AnalysisError:
            out[label] = None
    null = sorted(modes, key=lambda m: -m.weights["null"])[:2]
    out["null"] = {"eigenvalues": [m.eigenvalue for m in null], "moduli": [m.modulus for m in null]}
    out["spectral_radius"] = max(m.modulus for m in modes)
    return out


def stability_map(scenario: Scenario, delay: bool, periods=MAP_PERIODS, damping="fixed",
                  resolution: float = RESOLUTION) -> list[Limit]:
    """K_max at each sampling period of ``periods`` (the boundary in the (T, K) plane)."""
    return [stability_limit(scenario, "stiffness", delay=delay, period=T, damping=damping, resolution=resolution)
            for T in periods]


def analyze(scenario_name: str, out_dir=None, delay: bool | None = None, damping: str = "fixed", plots: bool = True,
            maps: bool = True, stride: int = 1, quiet: bool = False, **overrides) -> dict:
    """Linear analysis of one scenario: modes at the start, the half cycle and the end of its path, the
    self-motion eigenvalues along it, the stability limits (both delay settings). Prints the table,
    writes ``SCENARIO_poles.png`` and ``SCENARIO_stability.png`` into ``out_dir`` and returns the numbers."""
    sc = load_scenario(scenario_name, **overrides)
    path = linearize_path(sc, delay)
    T = sc.sampling_period
    ks = {"start": 0, "half": path.index(sc.half_cycle_time), "end": len(path.t) - 1}
    modes = {}
    for key, k in ks.items():
        try:
            modes[key] = {"t": float(path.t[k]), **_mode_summary(path.at(k))}
        except AnalysisError as exc:
            modes[key] = {"t": float(path.t[k]), "error": str(exc)}
    poles = path_poles(path, stride)
    excursion = null_eigen_excursion(path_poles(path, 1) if stride != 1 else poles)
    transfer = null_space_transfer(path)
    expected = expected_rest_modes(sc, delay=path.structure.delay)
    limits = {}
    for d in (False, True):
        limits[d] = {"stiffness": stability_limit(sc, "stiffness", delay=d, damping=damping),
                     "period": stability_limit(sc, "period", delay=d, damping=damping)}
    smaps = {d: stability_map(sc, d, damping=damping) for d in (False, True)} if maps else {}
    result = {"scenario": sc.name, "controller": sc.controller, "delay": path.structure.delay, "period": T,
              "modes": modes, "expected_rest": expected, "null_excursion": excursion, "null_transfer": transfer,
              "limits": limits, "maps": smaps, "gaps": path.gaps, "damping": damping, "resolution": RESOLUTION}
    if not quiet:
        print(format_analysis(result))
    if plots and out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        result["plots"] = [str(plot_poles(poles, sc, out / f"{sc.name}_poles.png")),
                           str(plot_stability(result, out / f"{sc.name}_stability.png"))]
        if not quiet:
            print("plots:\n" + "\n".join(f"  {p}" for p in result["plots"]))
    return result


def _c(z) -> str:
    z = complex(z)
    return f"{z.real:.6f}{z.imag:+.6f}j"


def format_analysis(res: dict, width: int = 100) -> str:
    """The analysis as text of at most ``width`` columns (long lists wrapped, indented)."""
    lines = [f"linear analysis of {res['scenario']} ({res['controller'].upper()}-C, T = {res['period'] * 1e3:g} ms, "
             f"{'one-sample delay' if res['delay'] else 'no delay'})", ""]
    lines.append(f"{'modes':10s} {'t [s]':>6s}  {'tangent lambda':>20s} {'wn':>7s} {'zeta':>6s}  "
                 f"{'normal lambda':>20s} {'wn':>7s} {'zeta':>6s}")
    lines.append(f"{'':10s} {'':6s}  {'':20s} {'rad/s':>7s} {'':6s}  {'':20s} {'rad/s':>7s}")
    nulls = []
    for key in ("start", "half", "end"):
        m = res["modes"][key]
        if "error" in m:
            lines.append(f"{key:10s} {m['t']:6.3f}  gap: {m['error']}")
            continue
        tg, nm, nl = m["tangent"], m["normal"], m["null"]

        def part(d):
            return f"{_c(d['eigenvalue']):>20s} {d['omega_n']:7.3f} {d['zeta']:6.4f}" if d else \
                f"{'-':>20s} {'':7s} {'':6s}"
        nulls.append(f"{key:8s} " + ", ".join(f"{v:.9f}" for v in nl["moduli"]))
        lines.append(f"{key:10s} {m['t']:6.3f}  {part(tg)}  {part(nm)}")
    e = res["expected_rest"]
    lines += ["self-motion |lambda|:"] + [f"  {v}" for v in nulls] + [
              "predicted at the rest state:",
              f"  tangent {_c(e['tangent'][np.argmax(e['tangent'].imag)])} (continuous: wn "
              f"{e['tangent_continuous'][0]:.3f} rad/s, zeta {e['tangent_continuous'][1]:.3f})",
              f"  normal {_c(e['normal'][np.argmax(e['normal'].imag)])} (continuous: wn "
              f"{e['normal_continuous'][0]:.2f} rad/s, zeta {e['normal_continuous'][1]:.3f}; mobility "
              f"u'JM^-1J'u = {e['normal_mobility']:.5f} 1/kg)",
              f"  self-motion {e['null'][0]:.6f}, {e['null'][1]:.6f} (exp(-K T) = {e['null_exp']:.6f})"]
    ex, tr = res["null_excursion"], res["null_transfer"]
    lines += ["", "self-motion along the path:",
              f"  per-sample |lambda| - 1: max {ex['max_modulus_minus_1']:+.3e} (t = {ex['t_max']:.3f} s), "
              f"min {ex['min_modulus_minus_1']:+.3e} (t = {ex['t_min']:.3f} s)",
              f"  transition product on the self-motion subspace P = [[{tr['P'][0, 0]:.4g}, {tr['P'][0, 1]:.4g} s], "
              f"[{tr['P'][1, 0]:.4g} 1/s, {tr['P'][1, 1]:.4g}]] (velocity gain {tr['velocity_gain']:.4g})",
              f"  residual self-motion velocity n.theta_dot(end) = {tr['residual_null_velocity']:+.4g} rad/s "
              f"(|theta_dot| = {tr['residual_qd_norm']:.4g}); d/d ln(amplitude) = "
              f"{tr['d_residual_d_log_amplitude']:+.4g} rad/s -> grows as amplitude^{tr['amplitude_exponent']:.3g}"]
    lines += ["", f"stability limits at the rest state (contact damping {res['damping']}, D = scenario value; "
              f"bisection on log10, bracket {res['resolution'] * 100:g} %):",
              f"  {'':12s} {'K_max at T = ' + format(res['period'] * 1e3, 'g') + ' ms':>28s} "
              f"{'T_max at K = scenario':>28s}"]
    for d, lim in res["limits"].items():
        lines.append(f"  {'delay' if d else 'no delay':12s} {lim['stiffness'].text():>28s} {lim['period'].text():>28s}")
    if res["maps"]:
        lines.append("  K_max [N/m] vs T [ms]:")
        for d, ls in res["maps"].items():
            lines.append(f"    {'delay' if d else 'no delay'}: " + ", ".join(
                f"{L.fixed['period'] * 1e3:g}: {L.text().split(' (')[0]}" for L in ls))
    if res["gaps"]:
        lines.append(f"  gaps (singular samples): {len(res['gaps'])}, first at t = {res['gaps'][0][0] * res['period']:.4f} s")
    out = []
    for line in lines:
        if len(line) <= width:
            out.append(line)
            continue
        indent = " " * (len(line) - len(line.lstrip()) + 4)
        out += textwrap.wrap(line, width, subsequent_indent=indent, break_on_hyphens=False)
    return "\n".join(out)


def plot_poles(poles: dict, scenario: Scenario, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    colours = {"tangent": "tab:blue", "normal": "tab:orange", "null": "tab:green", "held": "tab:grey"}
    fig, (ax, az) = plt.subplots(1, 2, figsize=(11, 5.2))
    th = np.linspace(0, 2 * np.pi, 400)
    for a in (ax, az):
        a.plot(np.cos(th), np.sin(th), "k-", lw=0.8)
    names = {"tangent": "tangent: motion along the arc", "normal": "normal: the force loop",
             "null": "null: self-motion", "held": "held: the torque held over a sample (delay)"}
    P, L = poles["poles"].ravel(), poles["labels"].ravel()
    for label, col in colours.items():
        sel = (L == label) & np.isfinite(P)
        if not np.any(sel):           # no pole of this class (e.g. no held torque without the delay): no entry
            continue
        for a, lab in ((ax, names[label]), (az, None)):
            a.plot(P[sel].real, P[sel].imag, ".", ms=2, color=col, label=lab)
        for a, p0 in ((ax, poles["poles"][0]), (az, poles["poles"][0])):
            s0 = (poles["labels"][0] == label)
            a.plot(p0[s0].real, p0[s0].imag, "x", color=col, ms=8)
    ax.set_aspect("equal")
    ax.set_xlim(-1.1, 1.1), ax.set_ylim(-1.1, 1.1)
    ax.set_title(f"{scenario.name}: closed-loop poles z of one sample period T = "
                 f"{scenario.sampling_period * 1e3:g} ms\nat the states along the path (x: at t = 0); "
                 "stable inside the unit circle", fontsize=9)
    ax.legend(loc="lower left", markerscale=4, fontsize=8)
    az.set_xlim(0.97, 1.005), az.set_ylim(-0.02, 0.02)
    az.set_title("zoom at z = 1 (tangent and self-motion)")
    for a in (ax, az):
        a.set_xlabel("Re z"), a.set_ylabel("Im z"), a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_stability(res: dict, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 5))
    for d, ls in (res["maps"] or {}).items():
        Ts = np.array([L.fixed["period"] for L in ls]) * 1e3
        K = np.array([L.value if L.status in ("limit", "non-monotone") else np.nan for L in ls])
        ax.loglog(Ts, K, "o-", label=f"K_max, {'one-sample delay' if d else 'no delay'}")
        top = [L.status == "stable over the range" for L in ls]
        col = ax.lines[-1].get_color()
        if any(top):
            ax.loglog(Ts[top], [STIFFNESS_RANGE[1]] * sum(top), "^", color=col)
        low = [L.status == "unstable over the range" for L in ls]
        if any(low):   # marked, not drawn as a number: unstable even at the smallest K
            ax.loglog(Ts[low], [STIFFNESS_RANGE[0] * 1.05] * sum(low), "v", color=col, ms=9,
                      label=f"unstable for all K ({'delay' if d else 'no delay'})")
    for d, lim in res["limits"].items():
        L = lim["period"]
        if L.status == "limit":
            ax.axvline(L.value * 1e3, ls=":", color="tab:red" if d else "tab:green",
                       label=f"T_max at K = {L.fixed['stiffness']:g} N/m, {'delay' if d else 'no delay'}")
    K0 = res["limits"][False]["period"].fixed["stiffness"]
    ax.loglog([res["period"] * 1e3], [K0], "k*", ms=12, label="scenario")
    ax.set_xlim(PERIOD_RANGE[0] * 1e3, PERIOD_RANGE[1] * 1e3), ax.set_ylim(*STIFFNESS_RANGE)
    ax.set_xlabel("sampling period T [ms]"), ax.set_ylabel("contact stiffness K [N/m]")
    ax.set_title(f"{res['scenario']}: largest stable contact stiffness K vs sampling period T\n"
                 f"(linearised at the rest state; contact damping "
                 f"{'D held at the scenario value' if res['damping'] == 'fixed' else 'D scaled with sqrt(K)'})"
                 ": stable below a curve",
                 fontsize=9)
    ax.grid(which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# ------------------------------------------------------------------ CLI hook (rnsfmu analyze)

def add_analyze_arguments(p):
    """Options of ``rnsfmu analyze SCENARIO`` (wired in rnsfmu/cli.py)."""
    p.add_argument("scenario", help="scenario name (see scenarios.toml)")
    p.add_argument("--out", default="results", help="output folder for the plots (default: results)")
    p.add_argument("--delay", action="store_true", help="linearise the path of the one-sample-delay loop")
    p.add_argument("--damping", choices=("fixed", "ratio"), default="fixed",
                   help="contact damping while K varies: fixed (D of the scenario) or ratio (D ~ sqrt(K))")
    p.add_argument("--set", dest="assignments", action="append", metavar="NAME=VALUE",
                   help="override a scenario entry or parameter by name (repeatable)")
    p.add_argument("--no-plots", action="store_true", help="do not write the PNG plots")
    p.add_argument("--no-maps", action="store_true", help="only the 1-D limits, not the (T, K) map")


def cmd_analyze(args) -> int:
    overrides = dict(parse_assignment(a) for a in (args.assignments or []))
    refusal = "" if args.scenario.endswith(".ssp") else get_family(scenario_family(args.scenario)).analysis_refusal
    if refusal:                # the family's reason the analysis does not apply (Family.analysis_refusal)
        print(f"rnsfmu: error: scenario {args.scenario!r} {refusal}", file=sys.stderr)
        return 2
    try:
        analyze(args.scenario, args.out, delay=True if args.delay else None, damping=args.damping,
                plots=not args.no_plots, maps=not args.no_maps, **overrides)
    except AnalysisError as exc:
        print(f"rnsfmu: error: {exc}", file=sys.stderr)
        return 2
    return 0

