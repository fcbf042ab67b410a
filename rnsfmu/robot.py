"""``rnsfmu robot``: a spatial scenario's law and path in libfranka's 1 kHz torque loop (pylibfranka).

One cycle per robot state, timed by the ROBOT's clock (``state.time``; 1 ms per state): ``readOnce()`` ->
the law -> ``writeOnce(Torques)``. What goes in and out:

* inputs of the law: the measured ``q``, ``dq``; the normal force f_meas = -n . O_F_ext_hat_K[0:3]
  (libfranka's estimate is the wrench the robot applies to its environment, so the environment's force on the
  TCP along the table normal n is its negative; docs/conventions.md: f_meas >= 0 presses); the path's
  references at the robot time since the loop began; the base wrench input 0 (a fixed-base robot measures
  none: the law's own model gives F_B, ``fb_mode`` 0);
* the command excludes gravity (the robot adds its own): the controller's ``fci_gravity`` = 1 (the law's
  torque minus g(q) of its model), or, for a controller without that option, its model's gravity set to 0;
* the law: the controller FMU through ``ssp.instance.FmuInstance`` (fmpy's FMU2Slave; ``law="fmu"``, default) or the exported C law
  (``law="c"``, ``rnsfmu.claw``); the path: ``rnsfmu.controller.path`` (the path FMU's CasADi function).

Safety (``Guard``): every command moves from the last one by at most ``TORQUE_RATE`` * 1 ms (libfranka's
torque-rate limit is 1000 N m/s; the first command starts from 0, so the law's torque ramps in); the motion
stops (a damping stop: the torque ramps to -D dq for ``STOP_TIME``, then ``motion_finished``) when a joint comes
within ``JOINT_MARGIN`` of a URDF limit or a joint speed exceeds ``SPEED_RATIO`` of its limit (``SafetyStop``,
one line naming the joint), on Ctrl-C, and at the end of the duration. A lost robot (the server killed, the
network) ends the loop at once with one line (libfranka's exception); the rows so far are kept in every case.

The run's files are those of ``rnsfmu run`` (``engines.write_results``: NAME.csv, NAME.json, NAME.meta.json,
or NAME.partial.csv and the error when it stopped early) with NAME = SCENARIO-robot, the same columns as the
spatial study's (the TCP from the controller's model at the measured q; ``tau`` the command sent, ``tau_cmd``
the law's; ``f_normal`` the estimate used) and the same figures, plus the loop's: cycles, late cycles
(states that came more than 1 ms of robot time after the previous one), the robot's
``control_command_success_rate``, the wall-clock rate and the law's evaluation time.
"""
from __future__ import annotations

import datetime
import json
import math
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from . import claw, sim_robot
from .controller.path import build_path
from .engines import ResultsNotWritten, build_dir, result_paths, write_results
from .families.spatial.scenarios import table_plant
from .families.spatial.study import add_derived, compute_metrics, record_columns
from .family import is_family
from .fmu.builder import build_fmu
from .fmu.spatial_models import identifiers, spatial_controller_spec
from .metrics import Table
from .plant.arms import arm_description
from .runs import one_line
from .scenarios import ScenarioError, arm_functions, load_scenario
from .ssp.instance import FmuInstance

CYCLE = 1.0e-3          # s: the FCI's period (robot time per state)
TORQUE_RATE = 900.0     # N m/s: the command's rate limit (libfranka's limit 1000 N m/s)
JOINT_MARGIN = 0.03     # rad: the guard's distance to a joint limit
SPEED_RATIO = 0.9       # the guard's share of each joint's speed limit
STOP_TIME = 0.3         # s: the damping stop
STOP_DAMPING = 5.0      # N m s/rad: D of the damping stop (joints 1-4; joints 5-7 a third of it)
SUFFIX = "-robot"       # the run's files: SCENARIO-robot.csv ...


class RobotError(RuntimeError):
    """A run that cannot start (bad scenario, no extra, no FMU): one line, nothing written."""


class SafetyStop(RuntimeError):
    """The guard stopped the motion (the message names the joint and the limit)."""


# ------------------------------------------------------------------ the law

def controller_values(s) -> dict[str, float]:
    """The controller FMU's parameters of the resolved scenario, the command without gravity (``fci_gravity``
    = 1, or the model's gravity 0 where the controller has no such option)."""
    v = dict(s.fmu_values()["controller"])
    if "fci_gravity" in v:
        v["fci_gravity"] = 1.0
    else:
        for a in "xyz":
            v[f"gravity_{a}"] = 0.0
    return v


def input_names(n: int) -> list[str]:
    """The controller FMU's inputs in the order of ``inputs_vector``."""
    xyz = "xyz"
    return ([f"theta[{k}]" for k in range(1, n + 1)] + [f"theta_dot[{k}]" for k in range(1, n + 1)] + ["f_meas"]
            + [f"{r}_{a}" for r in ("p_des", "v_des", "a_des") for a in xyz] + ["f_des"]
            + [f"base_{w}_{a}" for w in ("force", "moment") for a in xyz])


def output_names(n: int) -> list[str]:
    return ([f"tau[{k}]" for k in range(1, n + 1)]
            + ["saturated", "damping_active", "damping_factor", "cond_mobility", "kinetic_energy", "position_error",
               "orientation_error", "force_error"]
            + [f"F_B_{w}_{a}" for w in ("force", "moment") for a in "xyz"])


class FmuLaw:
    """The controller FMU through the runner's instance wrapper (``ssp.instance.FmuInstance``, on fmpy's FMU2Slave):
    ``outputs(u)`` (inputs set, outputs read: direct feedthrough) then ``step(t)`` (the FMU's doStep over one cycle:
    its integrators). ``values``: the scenario's parameters (names the FMU lacks are skipped)."""

    def __init__(self, fmu: Path, values: dict[str, float], n: int):
        self.inst = FmuInstance.open(fmu, name="controller")
        missing = [k for k in input_names(n) + output_names(n) if k not in self.inst.vars]
        if missing:
            self.inst.close()
            raise RobotError(f"{fmu.name}: no variables {missing[:3]}...: not a spatial controller FMU of {n} joints")
        self.inst.start({k: v for k, v in values.items() if k in self.inst.vars})
        self.vr_in = [self.inst.vr[k] for k in input_names(n)]
        self.vr_out = [self.inst.vr[k] for k in output_names(n)]
        self.guid = self.inst.md.guid

    def outputs(self, u) -> np.ndarray:
        self.inst.fmu.setReal(self.vr_in, u)
        return np.asarray(self.inst.fmu.getReal(self.vr_out))

    def step(self, t: float, h: float = CYCLE) -> None:
        self.inst.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)

    def close(self) -> None:
        self.inst.close()


class CLawAdapter:
    """The exported C law (``rnsfmu.claw``: exported for the scenario, built, loaded through ctypes) behind the
    interface of ``FmuLaw``; its state advances inside each evaluation (one per cycle)."""

    def __init__(self, s, values: dict[str, float], n: int, out_dir: Path, say=None):
        folder = Path(out_dir)
        try:
            claw.export_scenario(s, folder, record_time=min(0.05, s.stop_time), say=say)
            claw.build(folder)
            self.claw = claw.CLaw(folder, period=CYCLE)
            self.claw.set_params({k: v for k, v in values.items() if k in self.claw.param_names}, period=CYCLE)
        except (claw.CLawError, ScenarioError) as exc:
            raise RobotError(f"--law c: {exc}") from None
        spec = spatial_controller_spec(arm_description(s.arm), s.controller, identifiers(s.arm)[s.controller])
        names = [v.name for v in spec.outputs]          # the C law's outputs: the FMU's, in its order
        missing = [k for k in output_names(n) if k not in names]
        if self.claw.n_out != len(names) or missing:
            raise RobotError(f"--law c: the exported law has {self.claw.n_out} outputs, not the controller FMU's "
                             f"{len(names)} with {output_names(n)[:3]}...")
        self._pick = np.array([names.index(k) for k in output_names(n)])    # those the loop records
        self.guid = f"C law {self.claw.prefix} ({folder})"

    def outputs(self, u) -> np.ndarray:
        return self.claw.evaluate_flat(u)[self._pick]

    def step(self, t: float, h: float = CYCLE) -> None:
        pass                                   # evaluate_flat advanced the state by one period (1 ms, also
                                               # after a late cycle)

    def close(self) -> None:
        pass


def controller_fmu(s, fmu_dir: Path, say=None) -> Path:
    """The scenario's controller FMU in ``fmu_dir``, built (linux64, this machine) when missing or stale."""
    desc = arm_description(s.arm)
    mid = identifiers(s.arm)[s.controller]
    spec = spatial_controller_spec(desc, s.controller, mid)
    if say and not (Path(fmu_dir) / f"{mid}.fmu").is_file():
        say(f"building {mid} into {fmu_dir}")
    return build_fmu(spec, Path(fmu_dir))


# ------------------------------------------------------------------ the path and the guard

class Path_:
    """The scenario's references at time t: (p_des, v_des, a_des, f_des) from the path's CasADi function."""

    def __init__(self, s):
        self.f = build_path(s.n_segments)
        self.w = ca.DM(np.asarray(s.w))

    def __call__(self, t: float) -> np.ndarray:
        out = self.f(t, self.w)
        return np.concatenate([np.asarray(o).ravel() for o in out])


@dataclass
class Guard:
    """Joint-limit and speed guard and the torque-rate limit of the commands."""

    lower: np.ndarray
    upper: np.ndarray
    speed: np.ndarray
    names: list
    margin: float = JOINT_MARGIN
    speed_ratio: float = SPEED_RATIO
    rate: float = TORQUE_RATE
    last: np.ndarray = field(default=None)

    @classmethod
    def for_arm(cls, desc, **kw) -> "Guard":
        return cls(np.array([j.lower for j in desc.joints]), np.array([j.upper for j in desc.joints]),
                   np.array([j.velocity for j in desc.joints]), [j.name for j in desc.joints], **kw)

    def check(self, q, dq, t: float) -> None:
        """``SafetyStop`` when a joint is within the margin of a limit or faster than its share of the limit."""
        low = q - self.lower < self.margin
        high = self.upper - q < self.margin
        if np.any(low | high):
            k = int(np.argmax(low | high))
            lim = self.lower[k] if low[k] else self.upper[k]
            raise SafetyStop(f"safety stop at t = {t:.3f} s: joint {k + 1} ({self.names[k]}) at {q[k]:.4f} rad "
                             f"is within {self.margin:g} rad of its limit {lim:.4f} rad")
        fast = np.abs(dq) > self.speed_ratio * self.speed
        if np.any(fast):
            k = int(np.argmax(fast))
            raise SafetyStop(f"safety stop at t = {t:.3f} s: joint {k + 1} ({self.names[k]}) moves at "
                             f"{dq[k]:.3f} rad/s, above {self.speed_ratio:g} of its limit {self.speed[k]:g} rad/s")

    def limit_rate(self, tau) -> np.ndarray:
        """The command nearest ``tau`` within rate * 1 ms of the previous one (0 before the first)."""
        last = np.zeros_like(tau) if self.last is None else self.last
        step = self.rate * CYCLE
        self.last = last + np.clip(np.asarray(tau, dtype=float) - last, -step, step)
        return self.last


# ------------------------------------------------------------------ the loop

@dataclass
class LoopResult:
    rows: np.ndarray               # cycles x record columns (the study's, ee_* and derived filled later)
    cycles: int
    late_cycles: int
    robot_time: float
    wall_time: float
    success_rate: float
    law_seconds_max: float
    law_seconds_mean: float
    error: str = ""                # why it stopped early ("" when it ran to the end)
    safety_stop: bool = False


def control_loop(ctrl, torques, law, path, guard, s, duration: float, normal) -> LoopResult:
    """Run the torque loop on ``ctrl`` (``readOnce()`` -> (state, duration), ``writeOnce(cmd)``) until robot time
    ``duration``; ``torques(list)`` makes a command (``pylibfranka.Torques``). Never raises for a stop: the
    error is in the result."""
    n = len(s.theta0)
    cols = record_columns(n)
    ci = {c: i for i, c in enumerate(cols)}
    cap = int(round(duration / CYCLE)) + 2 + int(STOP_TIME / CYCLE) + 10
    rows = np.full((cap, len(cols)), np.nan)
    n_out = len(output_names(n))
    i_tau, i_cmd = ci["tau[1]"], ci["tau_cmd[1]"]
    i_diag = ci["saturated"]
    i_ref = ci["p_des_x"]
    normal = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    u = np.zeros(len(input_names(n)))
    law_times = []
    k, late, t0, t, error, safety = 0, 0, None, 0.0, "", False
    stop_until, success, t_law = None, math.nan, None
    wall0 = time.perf_counter()
    D = np.array([STOP_DAMPING] * 4 + [STOP_DAMPING / 3] * (n - 4)) if n > 4 else np.full(n, STOP_DAMPING)
    interrupted = 0
    while True:
        try:
            state, dur = ctrl.readOnce()
            if t0 is None:
                t0 = state.time.to_sec()
            t = state.time.to_sec() - t0
            if k > 0 and dur.to_sec() > 1.5 * CYCLE:
                late += 1
            success = float(getattr(state, "control_command_success_rate", math.nan))
            q, dq = np.asarray(state.q, dtype=float), np.asarray(state.dq, dtype=float)
            f_meas = -float(normal @ np.asarray(state.O_F_ext_hat_K, dtype=float)[:3])
            ref = path(t)
            finished = False
            if stop_until is None:
                try:
                    guard.check(q, dq, t)
                except SafetyStop as exc:
                    error, safety, stop_until = str(exc), True, t + STOP_TIME
            if stop_until is None and t_law is not None and t > t_law:
                law.step(t_law, t - t_law)              # the law's integrators over the robot time since its last
                t_law = None                            # outputs (1 ms, or more after a late cycle)
            if stop_until is None:
                u[:n], u[n:2 * n], u[2 * n] = q, dq, f_meas
                u[2 * n + 1:2 * n + 11] = ref
                u[2 * n + 11:] = 0.0
                c0 = time.perf_counter()
                y = law.outputs(u)
                law_times.append(time.perf_counter() - c0)
                target = y[:n]
                finished = t >= duration - 0.5 * CYCLE
            else:                                       # the damping stop
                y = np.full(n_out, np.nan)
                target = -D * dq
                finished = t >= stop_until - 0.5 * CYCLE
            tau = guard.limit_rate(target)
            cmd = torques(list(map(float, tau)))
            if finished:
                cmd.motion_finished = True
            ctrl.writeOnce(cmd)
            if stop_until is None:
                t_law = t
            if k < cap:
                r = rows[k]
                r[0] = t
                r[1:1 + n], r[1 + n:1 + 2 * n] = q, dq
                r[ci["f_normal"]] = f_meas
                r[i_tau:i_tau + n] = tau
                r[i_cmd:i_cmd + n] = y[:n]
                r[i_diag:i_diag + n_out - n] = y[n:]
                r[i_ref:i_ref + 10] = ref
                k += 1
            if finished:
                break
        except (KeyboardInterrupt, SystemExit) as exc:   # Ctrl-C, SIGTERM: the damping stop; twice: at once
            interrupted += 1
            what = "interrupted (Ctrl-C)" if isinstance(exc, KeyboardInterrupt) else "terminated"
            if interrupted > 1 or t0 is None:
                error = f"{what} at t = {t:.3f} s"
                break
            if stop_until is None or not error:
                error, stop_until = f"{what} at t = {t:.3f} s: stopped the motion", t + STOP_TIME
        except Exception as exc:  # noqa: BLE001 - libfranka's (network, control) and the law's: one line, rows kept
            error = f"the robot loop stopped at t = {t:.3f} s: {type(exc).__name__}: {one_line(exc)}"
            break
    wall = time.perf_counter() - wall0
    lt = np.asarray(law_times) if law_times else np.array([math.nan])
    return LoopResult(rows[:k], k, late, t, wall, success, float(np.max(lt)), float(np.mean(lt)), error, safety)


def replay_law(law, rows: np.ndarray, n: int = 7, period: float | None = None) -> np.ndarray:
    """The torques ``law`` (``FmuLaw`` or ``CLawAdapter``, fresh) gives for the inputs recorded in the loop's
    ``rows`` (``LoopResult.rows`` or the run's CSV: q, dq, f_normal, the references; the base wrench 0), one
    ``outputs`` + ``step`` per row as in the loop, over the rows the law ran (not the damping stop's). Each step
    spans the recorded robot time since the last row (as the loop steps an FMU), or ``period`` when given (as the
    exported C law advances its state: one period per evaluation, after a late cycle too)."""
    cols = record_columns(n)
    ci = {c: i for i, c in enumerate(cols)}
    rows = np.asarray(rows, dtype=float)
    ran = rows[np.isfinite(rows[:, ci["tau_cmd[1]"]])]
    u = np.zeros(len(input_names(n)))
    out = np.empty((len(ran), n))
    i_ref = ci["p_des_x"]
    t_law = ran[0, 0] if len(ran) else 0.0
    for k, r in enumerate(ran):
        if k:
            h = r[0] - ran[k - 1, 0] if period is None else period
            law.step(ran[k - 1, 0] if period is None else t_law, h)
            t_law += h
        u[:n], u[n:2 * n], u[2 * n] = r[1:1 + n], r[1 + n:1 + 2 * n], r[ci["f_normal"]]
        u[2 * n + 1:2 * n + 11] = r[i_ref:i_ref + 10]
        out[k] = law.outputs(u)[:n]
    return out


MOVE_KP = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])   # N m/rad: the move's joint PD (libfranka's
MOVE_KD = np.array([50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0])         # N m s/rad  joint impedance example gains)
MOVE_SPEED_RATIO = 0.2   # the ramp's peak joint speed, a share of each joint's limit
MOVE_MIN_TIME = 1.0      # s: the shortest ramp
MOVE_SETTLE = 0.5        # s: held at the start pose after the ramp
MOVE_TOLERANCE = 0.01    # rad: how close every joint must come


def ramp_to_start(ctrl, torques, q_goal, guard: Guard) -> float:
    """Bring the arm to ``q_goal`` in the torque session ``ctrl``: a quintic joint-space ramp (peak speed
    ``MOVE_SPEED_RATIO`` of each joint's limit, at least ``MOVE_MIN_TIME``) tracked by a joint PD (the robot
    compensates gravity), the commands rate limited and guarded as the law's, then held ``MOVE_SETTLE`` s; the
    session stays open for the law (the rate limiter continues from the move's last torque). Returns the robot
    time it took; ``SafetyStop`` from the guard, ``RobotError`` when the arm is not within ``MOVE_TOLERANCE``
    of the goal 2 s after the ramp."""
    goal = np.asarray(q_goal, dtype=float)
    state, _ = ctrl.readOnce()
    t0, q0 = state.time.to_sec(), np.asarray(state.q, dtype=float)
    delta = goal - q0
    T = max(MOVE_MIN_TIME, float(np.max(1.875 * np.abs(delta) / (MOVE_SPEED_RATIO * guard.speed))))
    while True:
        t = state.time.to_sec() - t0
        q, dq = np.asarray(state.q, dtype=float), np.asarray(state.dq, dtype=float)
        guard.check(q, dq, t)
        x = min(t / T, 1.0)
        q_ref = q0 + delta * (10 * x ** 3 - 15 * x ** 4 + 6 * x ** 5)
        dq_ref = delta * (30 * x ** 2 - 60 * x ** 3 + 30 * x ** 4) / T
        tau = guard.limit_rate(MOVE_KP * (q_ref - q) + MOVE_KD * (dq_ref - dq))
        ctrl.writeOnce(torques(list(map(float, tau))))
        if t >= T + MOVE_SETTLE and np.max(np.abs(q - goal)) < MOVE_TOLERANCE:
            return t
        if t >= T + 2.0:
            k = int(np.argmax(np.abs(q - goal)))
            raise RobotError(f"the move to the start pose did not arrive: joint {k + 1} at {q[k]:.4f} rad, "
                             f"{abs(q[k] - goal[k]):.4f} rad from theta0[{k + 1}] = {goal[k]:.4f} rad "
                             f"{t - T:.1f} s after the ramp")
        state, _ = ctrl.readOnce()


# ------------------------------------------------------------------ a run

def finish_table(rows: np.ndarray, s) -> Table:
    """The study's Table of the loop's rows: the TCP from the controller's model, qd_norm, cond_position."""
    n = len(s.theta0)
    cols = record_columns(n)
    data = np.array(rows, dtype=float, copy=True)
    p_arm = np.asarray(s.p if s.p is not None else s.q[:s.arm_np])
    if len(data):
        ee = arm_functions(table_plant(s.arm).arm)["ee"]
        th = data[:, 1:1 + n]
        pos = np.array([np.asarray(ee(q, p_arm)[0]).ravel() for q in th])
        i = cols.index("ee_x")
        data[:, i:i + 3] = pos
    add_derived(cols, data, s.arm, s.q[:s.arm_np])
    return Table(cols, data)


def loop_metrics(res: LoopResult) -> dict[str, float]:
    return {"loop_cycles": float(res.cycles), "loop_late_cycles": float(res.late_cycles),
            "loop_robot_time": float(res.robot_time), "loop_wall_time": float(res.wall_time),
            "loop_rate_hz": float(res.cycles / res.wall_time) if res.wall_time > 0 else math.nan,
            "loop_success_rate": float(res.success_rate), "law_seconds_max": res.law_seconds_max,
            "law_seconds_mean": res.law_seconds_mean, "safety_stop": float(res.safety_stop)}


def load(scenario: str, duration: float | None, overrides=None, scenarios_file=None):
    """The resolved spatial scenario, its stop time the run's duration."""
    over = dict(overrides or {})
    if duration is not None:
        if not (duration > 0 and math.isfinite(duration)):
            raise RobotError(f"--duration must be a positive number of seconds, got {duration!r}")
        over["stop_time"] = duration
    try:
        s = load_scenario(scenario, scenarios_file, **over)
    except ScenarioError as exc:
        raise RobotError(str(exc)) from None
    if not is_family(s, "spatial"):
        raise RobotError(f"scenario {scenario!r} is {s.family}: `rnsfmu robot` runs the spatial (fr3-*, panda-*) ones")
    if len(s.theta0) != 7:
        raise RobotError(f"scenario {scenario!r}: arm {s.arm!r} has {len(s.theta0)} joints; a Franka arm has 7")
    return s


def table_normal(s) -> np.ndarray:
    names = list(s.plant_names)
    return np.array([s.q[names.index(f"surface.normal_{a}")] for a in "xyz"])


def table_point(s) -> np.ndarray:
    names = list(s.plant_names)
    return np.array([s.q[names.index(f"surface.point_{a}")] for a in "xyz"])


def table_surface(s) -> tuple[float, float]:
    """The scenario's surface spring and damper (``surface.stiffness`` [N/m], ``surface.damping`` [N s/m])."""
    names = list(s.plant_names)
    return float(s.q[names.index("surface.stiffness")]), float(s.q[names.index("surface.damping")])


def table_mjcf(s, out_path, contact: str = "spring") -> Path:
    """The simulated FR3 on the scenario's table (``sim_robot.derive_mjcf``), shared by ``--sim`` and
    examples/mujoco_fr3.py: ``contact`` "spring" (default) a table top on the plant's surface spring and damper,
    "rigid" a fixed table (MuJoCo's soft contact only)."""
    if contact not in ("spring", "rigid"):
        raise RobotError(f"contact must be spring or rigid, got {contact!r}")
    k, d = table_surface(s) if contact == "spring" else (None, 0.0)
    return sim_robot.derive_mjcf(table_point(s), out_path, normal=table_normal(s), stiffness=k, damping=d)


def run(scenario: str, host: str | None = None, sim: bool = False, duration: float | None = None,
        out_dir=None, law: str = "fmu", overrides=None, scenarios_file=None, fmu_dir=None, say=print,
        server_python=None, on_server=None, realtime: bool = False, contact: str = "spring",
        move_to_start: bool = False, sim_start=None) -> dict:
    """One run of ``scenario`` on the robot at ``host`` or on franka-sim (``sim``); writes its files into
    ``out_dir`` and returns {"csv", "metrics", "error", "meta"}. ``RobotError`` before anything ran.
    ``on_server(server)`` is called once the simulated robot is up (the tests kill it there)."""
    if (host is None) == (not sim):
        raise RobotError("give --host ADDRESS (a robot) or --sim (franka-sim on 127.0.0.1), one of them")
    if law not in ("fmu", "c"):
        raise RobotError(f"--law must be fmu or c, got {law!r}")
    if contact not in ("spring", "rigid"):
        raise RobotError(f"--contact must be spring or rigid, got {contact!r}")
    move, moved = bool(move_to_start), 0.0
    s = load(scenario, duration, overrides, scenarios_file)      # the scenario's errors first, extras or not
    if sim and s.arm != "fr3":
        raise RobotError(f"--sim simulates an FR3; scenario {scenario!r} is for arm {s.arm!r} (use an fr3-* one)")
    try:
        import pylibfranka
    except ImportError:
        raise RobotError("`rnsfmu robot` needs pylibfranka: pip install 'rnsfmu[robot]'") from None
    name = f"{s.name}{SUFFIX}"
    out_dir = Path(out_dir if out_dir is not None else "results")
    result_paths(out_dir, name)
    fmu_dir = Path(fmu_dir) if fmu_dir is not None else build_dir() / "fmus"
    desc = arm_description(s.arm)
    values = controller_values(s)
    work = out_dir / f".{name}"
    work.mkdir(parents=True, exist_ok=True)
    if law == "fmu":
        fmu = controller_fmu(s, fmu_dir, say)
        the_law = FmuLaw(fmu, values, len(s.theta0))
    else:
        the_law = CLawAdapter(s, values, len(s.theta0), work / "claw", say)
    server = None
    normal = table_normal(s)
    try:
        if sim:
            from . import sim_robot
            try:
                mjcf = table_mjcf(s, work / "fr3_table.xml", contact)
                q_sim = s.theta0 if sim_start is None else np.asarray(sim_start, dtype=float)
                server = sim_robot.start_server(mjcf, q_sim, python=server_python, lockstep=not realtime)
            except sim_robot.SimError as exc:
                raise RobotError(str(exc)) from None
            host = server.host
            if on_server:
                on_server(server)
        try:
            robot = pylibfranka.Robot(host, pylibfranka.RealtimeConfig.kIgnore)
        except Exception as exc:  # noqa: BLE001 - libfranka's connection errors
            raise RobotError(f"cannot connect to the robot at {host}: {exc}") from None
        try:
            state = robot.read_once()
            q_now = np.asarray(state.q)
            off = np.abs(q_now - np.asarray(s.theta0))
            if np.max(off) > 0.05 and not move:
                k = int(np.argmax(off))
                raise RobotError(f"the robot is not at the scenario's start pose: joint {k + 1} at {q_now[k]:.4f} rad, "
                                 f"theta0[{k + 1}] = {s.theta0[k]:.4f} rad; move it there first (or --move-to-start)")
            guard = Guard.for_arm(desc)
            try:
                guard.check(q_now, np.zeros_like(q_now), 0.0)
            except SafetyStop as exc:
                raise RobotError(f"not started: {exc}") from None
            ctrl = robot.start_torque_control()
            if move:
                if say:
                    say(f"moving to the start pose (largest joint offset {np.max(off):.3f} rad)")
                try:
                    moved = ramp_to_start(ctrl, pylibfranka.Torques, s.theta0, guard)
                except SafetyStop as exc:
                    raise RobotError(f"the move to the start pose stopped: {exc}") from None
        except RobotError:
            raise
        except Exception as exc:  # noqa: BLE001 - libfranka's: the robot refused to start
            raise RobotError(f"the robot at {host} refused the torque control: {exc}") from None
        res = control_loop(ctrl, pylibfranka.Torques, the_law, Path_(s), guard, s, s.stop_time, normal)
    finally:
        the_law.close()
        if server is not None:
            server.stop()
    table = finish_table(res.rows, s)
    metrics = compute_metrics(table, s) if len(table.data) else {}
    metrics.update(loop_metrics(res))
    prov = {"scenario": s.name, "name": name, "family": s.family, "description": s.description,
            "engine": "robot", "robot": "franka-sim (127.0.0.1)" if sim else host, "law": law,
            "controller_guid": the_law.guid, "duration": s.stop_time, "overrides": dict(overrides or {}),
            "command": "gravity excluded (fci_gravity)" if "fci_gravity" in values else "gravity excluded (model g = 0)",
            "force": "f_meas = -n . O_F_ext_hat_K[0:3]", "torque_rate_limit": TORQUE_RATE,
            "python": platform.python_version(),
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "run_seconds": round(res.wall_time, 6), "error": res.error,
            "move_to_start_seconds": round(moved, 3) if move else None}
    if sim and server is not None:
        prov["mjcf"] = str(server.mjcf)
        prov["physics"] = "franka-sim paced to the wall clock" if realtime else "lock-step: one 1 ms step per command"
    # "finite": of what was measured and commanded on the rows the law ran (not the damping stop's; the base
    # wrench is not measured, its columns are empty)
    if len(table.data):
        cols = [i for i, c in enumerate(table.columns) if not c.startswith("base_")]
        ran = np.isfinite(table.data[:, table.columns.index("tau_cmd[1]")])
        metrics["finite"] = float(np.all(np.isfinite(table.data[np.ix_(ran, cols)])))
    csv = write_results(out_dir, name, table, prov, metrics, res.error)
    meta = result_paths(out_dir, name)["meta"]
    return {"csv": csv, "metrics": metrics, "error": res.error, "safety_stop": res.safety_stop,
            "meta": json.loads(meta.read_text()), "name": name}


# ------------------------------------------------------------------ the command line

def add_arguments(p) -> None:
    p.add_argument("scenario", nargs="?", help="a spatial scenario (fr3-rns21 ...: `rnsfmu list`)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--host", help="the robot's address (its FCI; the arm at the scenario's start pose)")
    where.add_argument("--sim", action="store_true", help="franka-sim on 127.0.0.1 with the FR3 on a table, started "
                       "for this run and stopped after (its own environment: docs/robot.md)")
    p.add_argument("--duration", type=float, default=None, help="robot time [s] (default: the scenario's stop_time)")
    p.add_argument("--out", default="results", help="output folder (default: results): SCENARIO-robot.csv, .json, "
                   ".meta.json")
    p.add_argument("--law", choices=("fmu", "c"), default="fmu", help="the controller FMU through fmpy (default) or "
                   "the exported C law (rnsfmu.claw)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override a scenario value "
                   "(as `rnsfmu run --set`)")
    p.add_argument("--realtime", action="store_true", help="with --sim: franka-sim's physics paced to the wall "
                   "clock (as shipped) instead of one physics step per torque command")
    p.add_argument("--move-to-start", action="store_true", help="first bring the arm to the scenario's start pose "
                   "(a slow joint-space ramp, rate limited and guarded), then run the law")
    p.add_argument("--contact", choices=("spring", "rigid"), default="spring", help="with --sim: the table's top on "
                   "the scenario's surface spring (default) or a fixed table (MuJoCo's contact only; docs/robot.md)")
    p.add_argument("--install-sim", action="store_true", help="only make the franka-sim server environment and exit")


def _overrides(items) -> dict:
    out = {}
    for item in items:
        if "=" not in item:
            raise RobotError(f"--set {item!r}: expected NAME=VALUE")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = float(v)
        except ValueError:
            out[k.strip()] = v.strip()
    return out


def cmd(args) -> int:
    try:
        if args.install_sim:
            from . import sim_robot
            try:
                print(sim_robot.server_python())
            except sim_robot.SimError as exc:
                raise RobotError(str(exc)) from None
            return 0
        if not args.scenario:
            raise RobotError("give a SCENARIO (e.g. fr3-rns21) and --host ADDRESS or --sim")
        res = run(args.scenario, host=args.host, sim=args.sim, duration=args.duration, out_dir=args.out,
                  law=args.law, overrides=_overrides(args.set), realtime=args.realtime, contact=args.contact,
                  move_to_start=args.move_to_start,
                  say=lambda m: print(m, file=sys.stderr))
    except (RobotError, ResultsNotWritten) as exc:
        print(f"rnsfmu robot: error: {one_line(exc)}", file=sys.stderr)
        return 2
    m = res["metrics"]
    written = res["csv"]
    if res["error"]:
        print(f"rnsfmu robot: {res['error']} ({int(m.get('loop_cycles', 0))} cycles kept in {written})",
              file=sys.stderr)
        return 130 if res["error"].startswith("interrupted") else 1
    print(f"{res['name']}: {int(m['loop_cycles'])} cycles in {m['loop_robot_time']:.3f} s of robot time "
          f"({m['loop_rate_hz']:.0f} Hz of wall clock, {int(m['loop_late_cycles'])} late, success rate "
          f"{m['loop_success_rate']:.3f}); max TCP error {m['max_position_error']:.2e} m, force error after 1 s "
          f"{m['max_force_error_after_1s']:.2e} N, peak |qd| {m['peak_qd_norm']:.3f} rad/s; wrote {written}, "
          f".json, .meta.json")
    return 0
