"""rnsfmu robot: the libfranka torque loop (rnsfmu/robot.py), its guard and rate limit, the simulated FR3
(rnsfmu/sim_robot.py + franka-sim in its own environment), examples/mujoco_fr3.py.

The loop's logic runs on a crafted robot (a fake ``readOnce``/``writeOnce``) in the fast suite; the runs through
pylibfranka and franka-sim are slow (they start the server themselves on 127.0.0.1, stop it by its PID and
judge in robot time) and skip with one line where the [robot] extra or the server environment is missing."""
import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from rnsfmu import robot
from rnsfmu.plant.arms import FR3_READY, arm_description
from rnsfmu.robot import CYCLE, Guard, SafetyStop, control_loop, output_names

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------ a crafted robot

class _Dur:
    def __init__(self, s):
        self.s = s

    def to_sec(self):
        return self.s


class FakeState:
    def __init__(self, t, q, dq, F):
        self.time, self.q, self.dq, self.O_F_ext_hat_K = _Dur(t), q, dq, F
        self.control_command_success_rate = 1.0


class FakeControl:
    """States from ``script(k, last_command)`` -> (q, dq, F) every 1 ms (``skip`` extra ms at some cycles);
    ``fail_at``: readOnce raises there (a lost robot)."""

    def __init__(self, script, fail_at=None, skip=()):
        self.script, self.fail_at, self.skip = script, fail_at, set(skip)
        self.k, self.t, self.sent, self.last = 0, 5.0, [], None

    def readOnce(self):
        if self.fail_at is not None and self.k == self.fail_at:
            raise ConnectionError("libfranka: UDP receive: Timeout")
        dt = CYCLE * (2 if self.k in self.skip else 1)
        self.t += dt if self.k else 0.0
        q, dq, F = self.script(self.k, self.last)
        self.k += 1
        return FakeState(self.t, q, dq, F), _Dur(dt)

    def writeOnce(self, cmd):
        self.sent.append(cmd)
        self.last = cmd


class Cmd:
    def __init__(self, tau):
        self.tau_J, self.motion_finished = tau, False


class FakeLaw:
    """tau = a constant (or f(u)); records the inputs it saw."""

    def __init__(self, tau, n=7):
        self.tau, self.n, self.inputs, self.steps = np.asarray(tau, float), n, [], []

    def outputs(self, u):
        self.inputs.append(np.array(u))
        return np.concatenate([self.tau, np.zeros(len(output_names(self.n)) - self.n)])

    def step(self, t, h=CYCLE):
        self.steps.append((t, h))


@pytest.fixture(scope="module")
def scenario():
    return robot.load("fr3-rns21", 0.2)


def _guard():
    return Guard.for_arm(arm_description("fr3"))


def _still(k, last):
    return FR3_READY, np.zeros(7), [0.0] * 6


def test_guard_names_the_joint_near_its_limit_and_the_fast_one():
    g = _guard()
    g.check(FR3_READY, np.zeros(7), 0.0)
    q = FR3_READY.copy()
    q[3] = -3.0481 + 0.01                          # joint 4's lower limit -3.0481
    with pytest.raises(SafetyStop, match=r"joint 4 \(joint4\) at -3.0381 rad is within 0.03 rad of its limit -3.0481"):
        g.check(q, np.zeros(7), 1.5)
    dq = np.zeros(7)
    dq[5] = -0.95 * 4.18                           # joint 6: 4.18 rad/s
    with pytest.raises(SafetyStop, match=r"joint 6 \(joint6\) moves at -3.971 rad/s, above 0.9 of its limit 4.18"):
        g.check(FR3_READY, dq, 2.0)


def test_rate_limit_ramps_from_zero_below_libfrankas_limit():
    g = _guard()
    target = np.array([10.0, -3.0, 0.2, 0, 0, 0, 0])
    seq = [g.limit_rate(target).copy() for _ in range(15)]
    steps = np.diff(np.vstack([np.zeros(7)] + seq), axis=0)
    assert np.max(np.abs(steps)) <= robot.TORQUE_RATE * CYCLE + 1e-12 < 1000.0 * CYCLE
    np.testing.assert_allclose(seq[0], [0.9, -0.9, 0.2, 0, 0, 0, 0])
    np.testing.assert_allclose(seq[-1], target)                        # reached after 10/0.9 cycles


def test_loop_feeds_the_law_and_writes_the_ramped_command(scenario):
    ctrl, law = FakeControl(lambda k, last: (FR3_READY, np.zeros(7), [0, 0, -7.5, 0, 0, 0])), FakeLaw([2.0] * 7)
    res = control_loop(ctrl, Cmd, law, robot.Path_(scenario), _guard(), scenario, 0.2, (0, 0, 1))
    assert res.error == "" and not res.safety_stop
    assert res.cycles == 201 and res.rows[-1, 0] == pytest.approx(0.2) and ctrl.sent[-1].motion_finished
    assert not any(c.motion_finished for c in ctrl.sent[:-1])
    u = law.inputs[0]
    np.testing.assert_array_equal(u[:7], FR3_READY)
    assert u[14] == 7.5                            # f_meas = -n . O_F_ext_hat_K: the robot pushes down 7.5 N
    np.testing.assert_allclose(u[15:18], robot.table_point(scenario), atol=1e-12)   # p_des at t = 0: the start
    np.testing.assert_array_equal(u[25:], 0.0)     # no base wrench measured
    taus = np.array([c.tau_J for c in ctrl.sent])
    np.testing.assert_allclose(taus[:3, 0], [0.9, 1.8, 2.0])
    assert len(law.steps) == 200                   # each before the next outputs: over [t_k, t_k+1]
    np.testing.assert_allclose(np.array(law.steps), [(k * CYCLE, CYCLE) for k in range(200)], atol=1e-12)


def test_loop_counts_late_cycles(scenario):
    ctrl, law = FakeControl(_still, skip={10, 20, 30}), FakeLaw([0.0] * 7)
    res = control_loop(ctrl, Cmd, law, robot.Path_(scenario), _guard(), scenario, 0.1, (0, 0, 1))
    assert res.late_cycles == 3 and res.rows[-1, 0] >= 0.1 - 1e-9 and res.cycles == 98
    h = np.array([step[1] for step in law.steps])  # the law's integrators step over the robot time between
    assert np.sum(np.isclose(h, 2 * CYCLE)) == 3 and np.sum(np.isclose(h, CYCLE)) == len(h) - 3   # its outputs
    assert sum(h) == pytest.approx(res.rows[-1, 0])


def test_lost_robot_ends_the_loop_with_one_line_and_its_rows(scenario):
    ctrl = FakeControl(_still, fail_at=57)
    res = control_loop(ctrl, Cmd, FakeLaw([1.0] * 7), robot.Path_(scenario), _guard(), scenario, 0.2, (0, 0, 1))
    assert res.cycles == 57 and "\n" not in res.error
    assert res.error == ("the robot loop stopped at t = 0.056 s: ConnectionError: libfranka: UDP receive: Timeout")


def test_joint_limit_stops_the_motion_with_damping(scenario):
    def drift(k, last):                            # joint 1 runs towards its upper limit 2.7501 at 2 rad/s
        q = FR3_READY.copy()
        q[0] = 2.6 + 2.0 * k * CYCLE
        dq = np.zeros(7)
        dq[0] = 2.0
        return q, dq, [0.0] * 6
    ctrl = FakeControl(drift)
    res = control_loop(ctrl, Cmd, FakeLaw([1.0] * 7), robot.Path_(scenario), _guard(), scenario, 10.0, (0, 0, 1))
    assert res.safety_stop and "joint 1 (joint1)" in res.error and "of its limit 2.7501 rad" in res.error
    k_stop = int(np.argmax(np.isnan(res.rows[:, robot_col("tau_cmd[1]")])))
    assert 2.7501 - res.rows[k_stop, 1] < robot.JOINT_MARGIN <= 2.7501 - res.rows[k_stop - 1, 1]
    assert res.rows[-1, 0] - res.rows[k_stop, 0] == pytest.approx(robot.STOP_TIME, abs=1.5 * CYCLE)
    taus = np.array([c.tau_J[0] for c in ctrl.sent])
    assert taus[-1] == pytest.approx(-robot.STOP_DAMPING * 2.0)       # the damping torque -D dq, rate limited
    assert ctrl.sent[-1].motion_finished and np.max(np.abs(np.diff(taus))) <= robot.TORQUE_RATE * CYCLE + 1e-12


def robot_col(name):
    from rnsfmu.families.spatial.study import record_columns
    return record_columns(7).index(name)


def test_ctrl_c_stops_the_motion_and_keeps_the_rows(scenario):
    class Interrupting(FakeControl):
        def readOnce(self):
            if self.k == 40:
                self.k += 1
                raise KeyboardInterrupt
            return super().readOnce()
    ctrl = Interrupting(_still)
    res = control_loop(ctrl, Cmd, FakeLaw([1.0] * 7), robot.Path_(scenario), _guard(), scenario, 10.0, (0, 0, 1))
    assert res.error.startswith("interrupted (Ctrl-C) at t = 0.039 s") and ctrl.sent[-1].motion_finished
    assert res.rows[-1, 0] == pytest.approx(0.039 + robot.STOP_TIME, abs=2 * CYCLE)


class Inertias:
    """A crafted arm: each joint an inertia I (kg m^2) under the commanded torque (the robot cancels gravity)."""

    def __init__(self, q0, inertia=0.5):
        self.q, self.dq, self.I = np.array(q0, float), np.zeros(7), inertia

    def __call__(self, k, last):
        if last is not None:
            self.dq = self.dq + CYCLE * np.asarray(last.tau_J) / self.I
            self.q = self.q + CYCLE * self.dq
        return self.q.copy(), self.dq.copy(), [0.0] * 6


def test_move_to_start_ramps_there_within_the_limits():
    g = _guard()
    start = FR3_READY + np.array([0.4, -0.2, 0, 0.3, 0, 0, -0.5])
    arm = Inertias(start)
    ctrl = FakeControl(arm)
    took = robot.ramp_to_start(ctrl, Cmd, FR3_READY, g)
    assert np.max(np.abs(arm.q - FR3_READY)) < robot.MOVE_TOLERANCE and not any(c.motion_finished for c in ctrl.sent)
    T = max(robot.MOVE_MIN_TIME, np.max(1.875 * np.abs(FR3_READY - start) / (robot.MOVE_SPEED_RATIO * g.speed)))
    assert T + robot.MOVE_SETTLE <= took < T + 2.0
    taus = np.array([c.tau_J for c in ctrl.sent])
    assert np.max(np.abs(np.diff(taus, axis=0))) <= robot.TORQUE_RATE * CYCLE + 1e-12
    assert g.last is not None and np.allclose(g.last, taus[-1])       # the law's ramp continues from here


def test_move_to_start_that_cannot_arrive_says_so():
    class Stuck(Inertias):
        def __call__(self, k, last):                 # a joint 4 that does not move (held by something)
            q, dq, F = super().__call__(k, last)
            self.q[3], self.dq[3] = FR3_READY[3] + 0.2, 0.0
            return self.q.copy(), self.dq.copy(), F
    ctrl = FakeControl(Stuck(FR3_READY + np.array([0, 0, 0, 0.2, 0, 0, 0])))
    with pytest.raises(robot.RobotError, match=r"did not arrive: joint 4 at .* 0.2000 rad from theta0\[4\]"):
        robot.ramp_to_start(ctrl, Cmd, FR3_READY, _guard())


def test_cli_refuses_bad_input_with_one_line(capsys):
    from rnsfmu import cli
    cases = [(["robot", "fr3-rns21"], "give --host ADDRESS"),
             (["robot", "study1-rns", "--sim"], "is planar"),
             (["robot", "panda-rns", "--sim"], "--sim simulates an FR3"),
             (["robot", "fr3-rns21", "--sim", "--duration", "-1"], "--duration must be a positive"),
             (["robot", "nosuch", "--sim"], "nosuch")]
    for argv, text in cases:
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert text in err and "\n" not in err, err


# ------------------------------------------------------------------ through pylibfranka and franka-sim

def _sim_or_skip():
    pytest.importorskip("pylibfranka", reason="the [robot] extra is not installed")
    from rnsfmu.sim_robot import SimError, menagerie_fr3, server_python
    try:
        menagerie_fr3()
        return server_python(create=False)
    except SimError as exc:
        pytest.skip(f"no simulated FR3: {exc}")


@pytest.fixture(scope="module")
def plant_run(tmp_path_factory):
    """fr3-rns21 for 10 s on the project's own FR3 plant (the reference engine: the plant FMU's CasADi model,
    equal to the FMU's run to 1e-9, without compiling the plant FMU)."""
    from rnsfmu import cli
    out = tmp_path_factory.mktemp("plant")
    assert cli.main(["run", "fr3-rns21", "--engine", "reference", "--set", "stop_time=10", "--out", str(out),
                     "--no-progress"]) == 0
    return json.loads((out / "fr3-rns21.json").read_text())


@pytest.mark.slow
def test_ten_second_wipe_on_franka_sim_is_within_bounds_of_the_plant(tmp_path, plant_run, record):
    python = _sim_or_skip()
    res = robot.run("fr3-rns21", sim=True, duration=10.0, out_dir=tmp_path, server_python=python, say=None)
    m, p = res["metrics"], plant_run
    record("franka-sim vs plant", {k: m[k] for k in ("max_position_error", "max_force_error_after_1s",
                                                     "peak_qd_norm", "final_drift", "loop_rate_hz")})
    assert res["error"] == "" and not res["safety_stop"], res["error"]
    assert m["loop_robot_time"] == pytest.approx(10.0, abs=2e-3)      # judged in robot time
    assert m["loop_success_rate"] > 0.5
    meta = res["meta"]
    assert meta["provenance"]["engine"] == "robot" and meta["provenance"]["partial"] is False
    assert (tmp_path / "fr3-rns21-robot.csv").is_file() and (tmp_path / "fr3-rns21-robot.json").is_file()
    # the stated bounds (docs/robot.md; measured 2.0e-2 m, 0.21 rad, 0.72 N, drift 0.07 rad): the simulated FR3's
    # Coulomb joint friction (0.25-1.14 N m), armature and damping are unknown to the law (no integral action in
    # fr3-rns21); the project's plant with that friction gives 1.9e-2 m, 0.20 rad, 0.69 N
    assert m["max_position_error"] < 3e-2 and m["max_orientation_error"] < 0.3
    assert m["max_force_error_after_1s"] < 1.5
    assert m["peak_qd_norm"] < 1.5 * p["peak_qd_norm"] + 0.2
    assert m["final_drift"] < p["final_drift"] + 0.1
    assert m["max_range_excess"] == 0.0 and m["max_qd_ratio"] < 0.45 and m["finite"] == 1.0


@pytest.mark.slow
def test_killing_the_server_mid_run_ends_the_loop_with_its_rows(tmp_path):
    python = _sim_or_skip()
    servers = []

    def kill_later(server):
        servers.append(server)
        threading.Timer(4.0, lambda: os.kill(server.pid, signal.SIGKILL)).start()
    res = robot.run("fr3-rns21", sim=True, duration=30.0, out_dir=tmp_path, server_python=python, say=None,
                    on_server=kill_later)
    assert res["error"] and "\n" not in res["error"] and res["error"].startswith("the robot loop stopped at t = ")
    assert not servers[0].alive()
    assert 0 < res["metrics"]["loop_cycles"] and res["metrics"]["loop_robot_time"] < 30.0
    partial = tmp_path / "fr3-rns21-robot.partial.csv"
    assert partial.is_file() and len(partial.read_text().splitlines()) == res["metrics"]["loop_cycles"] + 1
    assert res["meta"]["provenance"]["error"] == res["error"]


@pytest.mark.slow
def test_mujoco_example_presses_and_tracks(tmp_path):
    """examples/mujoco_fr3.py, 3 s of fr3-rns21 on the sprung table: the force loop holds (no chatter: the
    rigid table's period-2 oscillation is test_fr3.py's feedthrough test), the bounds of docs/robot.md."""
    pytest.importorskip("mujoco", reason="the [robot] extra is not installed")
    from rnsfmu.sim_robot import SimError, menagerie_fr3
    try:
        menagerie_fr3()
    except SimError as exc:
        pytest.skip(str(exc))
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "mujoco_fr3.py"), "fr3-rns21", "3.0"],
                       capture_output=True, text=True, check=True, timeout=900)
    lines = r.stdout.strip().splitlines()
    cols = lines[0].split(",")
    data = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    assert len(data) == 3001 and np.all(np.isfinite(data))
    c = {k: data[:, i] for i, k in enumerate(cols)}
    pressed = c["t"] >= 1.0                                      # the force ramp to f_des = 10 N ends at 1 s
    assert np.max(np.abs(np.diff(c["f_normal"][pressed]))) < 0.2    # smooth: measured 0.03 N a step (rigid: 93)
    assert np.all(np.abs(c["f_normal"][pressed] - 10.0) < 1.5)  # measured 9.4 .. 10.7 N
    assert np.max(c["position_error"]) < 3e-2                   # measured 1.9e-2 m: joint friction, no integral
    assert np.max(np.abs(c["tcp_z"][pressed] - c["p_des_z"][pressed])) < 2e-3


@pytest.mark.slow
def test_c_law_on_franka_sim_gives_the_fmu_laws_torques(tmp_path):
    """`--law c` end to end (the exported C law through rnsfmu.claw, built for the scenario) on franka-sim, a law
    with a state (fr3-rns-deploy: the task integrators); the controller FMU fed the same recorded inputs, one
    doStep per cycle, gives the same torques to 1e-9 N m."""
    python = _sim_or_skip()
    from rnsfmu.metrics import Table
    from rnsfmu.families.spatial.study import record_columns
    res = robot.run("fr3-rns-deploy", sim=True, duration=2.0, out_dir=tmp_path, law="c", server_python=python,
                    say=None)
    assert res["error"] == "" and not res["safety_stop"], res["error"]
    assert res["meta"]["provenance"]["law"] == "c" and res["metrics"]["finite"] == 1.0
    table = Table.read_csv(res["csv"])
    rows = np.column_stack([table[c] for c in record_columns(7)])
    s = robot.load("fr3-rns-deploy", 2.0)
    from rnsfmu.engines import build_dir
    fmu = robot.controller_fmu(s, build_dir() / "fmus")
    law = robot.FmuLaw(fmu, robot.controller_values(s), 7)
    try:
        # the FMU stepped one period per cycle, as the C law advances its state (after a late cycle too; the loop
        # steps an FMU over the robot time instead): every cycle compares, however loaded the machine
        tau_fmu = robot.replay_law(law, rows, period=robot.CYCLE)
    finally:
        law.close()
    ran = np.isfinite(rows[:, record_columns(7).index("tau_cmd[1]")])
    tau_c = rows[ran][:, record_columns(7).index("tau_cmd[1]"):][:, :7]
    # every cycle the loop ran (2001 in 2 s of robot time; fewer when a loaded machine makes some late: the loop
    # runs by the robot's clock) had the law's torque, and the law did something
    m = res["metrics"]
    assert m["loop_robot_time"] >= 2.0 - 0.5 * robot.CYCLE, m
    assert m["loop_cycles"] == 2001 or (1000 < m["loop_cycles"] < 2001 and m["loop_late_cycles"] > 0), m
    assert len(tau_c) == m["loop_cycles"] and np.max(np.abs(tau_c)) > 1.0
    assert np.max(np.abs(tau_fmu - tau_c)) < 1e-9, np.max(np.abs(tau_fmu - tau_c))


@pytest.mark.slow
def test_move_to_start_on_franka_sim(tmp_path):
    """The simulated FR3 started away from the start pose: refused without --move-to-start (nothing written),
    with it the ramp brings it there and the law runs (1 s)."""
    python = _sim_or_skip()
    away = FR3_READY + np.array([0.2, 0, 0, 0, 0, 0, 0.4])      # joint 1 and the wrist: the tool stays over the table
    with pytest.raises(robot.RobotError, match="not at the scenario's start pose: joint 7 .* --move-to-start"):
        robot.run("fr3-rns21", sim=True, duration=1.0, out_dir=tmp_path / "no", server_python=python, say=None,
                  sim_start=away)
    assert not list((tmp_path / "no").glob("*.csv"))
    res = robot.run("fr3-rns21", sim=True, duration=1.0, out_dir=tmp_path, server_python=python, say=None,
                    sim_start=away, move_to_start=True)
    assert res["error"] == "" and not res["safety_stop"], res["error"]
    took = res["meta"]["provenance"]["move_to_start_seconds"]
    assert robot.MOVE_MIN_TIME + robot.MOVE_SETTLE <= took < 4.0
    m = res["metrics"]          # 1001 cycles over 1 s of robot time (fewer if a loaded machine makes some late)
    assert m["max_position_error"] < 5e-3 and m["loop_robot_time"] >= 1.0 - 0.5 * robot.CYCLE, m
    assert m["loop_cycles"] == 1001 or (500 < m["loop_cycles"] < 1001 and m["loop_late_cycles"] > 0), m
