"""Arms the package does not special-case (issue 10 item 4): URDF arms of example-robot-data by the user's route.

A scenarios file of the user's (examples/other_arms.toml) names each arm by its URDF; ``rnsfmu run NAME
--scenarios-file FILE`` resolves it, builds its four FMUs and runs them on fmpy. Two arms:

* the UFactory xArm7 (7 revolute joints, one redundant DOF like the Panda): both laws track within the Panda's
  tolerances (TCP position in the plane 1e-4 m, orientation 1e-3 rad, normal force after 1 s 1e-2 N);
* the UR5 (6 joints, no redundancy): M_Al and J are square, so M_Al^+ = M_Al^-1 and the null-space terms of
  RNS-C ((21), (23)) and OS-C ((6), the joint-space gravity and posture terms, N^T = I - J^T J_M#^T = 0) vanish
  identically; both laws still run and track, and they prescribe the same joint motion.

The FMUs of each arm are built once per session into build/fmus (content-hash cached: 2-4 min of CPU per arm
the first time, nothing afterwards); the runs are 1-3 s long.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from rnsfmu import engines
from rnsfmu.families.spatial import study as spatial_study
from rnsfmu.plant.arms import arm_description, urdf_arm
from rnsfmu.plant.description import DescriptionError, panda_urdf_path
from rnsfmu.scenarios import ScenarioError, load_scenario, scenario_family, scenario_names

ROOT = Path(__file__).resolve().parents[1]
FMU_DIR = ROOT / "build" / "fmus"
FILE = ROOT / "examples" / "other_arms.toml"
ROBOTS = panda_urdf_path().parents[2]            # example-robot-data's robots/ folder
XARM7 = ROBOTS / "xarm_description" / "urdf" / "xarm7.urdf"
UR5 = ROBOTS / "ur_description" / "urdf" / "ur5_robot.urdf"
XARM7_Q0 = [0.0, 0.2, 0.0, 0.9, 0.0, 0.7, 0.0]
UR5_Q0 = [0.0, 0.35, -2.0, 0.1, -1.57, -1.57]
XARM7_SPEC = {"urdf": str(XARM7), "root": "link_base", "tip": "link_eef", "name": "xarm7", "q0": XARM7_Q0}
UR5_SPEC = {"urdf": str(UR5), "root": "base_link", "tip": "tool0", "name": "ur5", "q0": UR5_Q0}
SCENARIOS = ["xarm7-rns", "xarm7-os", "ur5-rns", "ur5-os"]
TOL = {"max_position_error": 1e-4, "max_orientation_error": 1e-3, "max_force_error_after_1s": 1e-2}


@pytest.fixture(scope="session", autouse=True)
def robots_variable():
    """The scenarios file finds the URDFs through $EXAMPLE_ROBOT_DATA."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("EXAMPLE_ROBOT_DATA", str(ROBOTS))
        yield


@pytest.fixture(scope="session")
def arm_fmus(robots_variable) -> dict[str, dict[str, Path]]:
    """arm -> {model identifier: .fmu} for the xArm7 and the UR5, built once (cached in build/fmus)."""
    from rnsfmu.fmu.spatial_models import build_arm
    out = {}
    for scenario in ("xarm7-rns", "ur5-rns"):
        s = load_scenario(scenario, scenarios_file=FILE)
        engines.build_fmus(s, FMU_DIR)
        out[s.arm] = build_arm(arm_description(s.arm), FMU_DIR, name=s.arm)     # all up to date: the paths
    return out


# --------------------------------------------------------------------------- the URDF arm spec

def test_the_chains_are_what_they_claim():
    xarm, ur5 = arm_description(urdf_arm(XARM7_SPEC)), arm_description(urdf_arm(UR5_SPEC))
    assert (xarm.n, ur5.n) == (7, 6)
    for desc in (xarm, ur5):
        assert all(np.linalg.eigvalsh(link.inertia).min() > 0 and link.mass > 0.1 for link in desc.links)
        assert all(np.isfinite(j.effort) and np.isfinite(j.velocity) for j in desc.joints)
    assert np.array_equal(xarm.q0, XARM7_Q0) and xarm.joints[3].lower == pytest.approx(-0.19198)


def test_a_urdf_arm_is_cached_by_its_content_and_a_name_means_one_arm(tmp_path):
    name = urdf_arm(XARM7_SPEC)
    desc = arm_description(name)
    copy = tmp_path / "robot.urdf"
    shutil.copy(XARM7, copy)
    assert urdf_arm({**XARM7_SPEC, "urdf": str(copy)}) == name and arm_description(name) is desc   # same content
    with pytest.raises(DescriptionError, match="'xarm7' already stands for another arm"):
        urdf_arm({**XARM7_SPEC, "q0": [0.1] * 7})
    copy.write_text(copy.read_text().replace('velocity="3.14"', 'velocity="3.0"', 1))
    with pytest.raises(DescriptionError, match="already stands for another arm"):
        urdf_arm({**XARM7_SPEC, "urdf": str(copy)})
    with pytest.raises(DescriptionError, match="'panda' already stands for another arm"):
        urdf_arm({**XARM7_SPEC, "name": "panda"})
    with pytest.raises(DescriptionError, match="cannot be part of an FMU name"):
        urdf_arm({**XARM7_SPEC, "name": "x-arm"})
    with pytest.raises(DescriptionError, match=r"missing \['tip'\]; valid: urdf, root, tip, name, q0"):
        urdf_arm({"urdf": str(XARM7), "root": "link_base"})
    with pytest.raises(DescriptionError, match="q0 must be a finite 7-vector"):
        urdf_arm({**XARM7_SPEC, "name": "xarm7b", "q0": [0.0] * 6})
    with pytest.raises(DescriptionError, match="URDF file not readable"):
        urdf_arm({**XARM7_SPEC, "urdf": str(tmp_path / "nosuch.urdf")})


def test_the_scenarios_file_is_read_next_to_the_built_in_one(tmp_path):
    assert set(SCENARIOS) <= set(scenario_names("spatial", FILE)) and not set(SCENARIOS) & set(scenario_names())
    assert scenario_family("xarm7-os", FILE) == "spatial" and load_scenario("panda-rns").arm == "panda"
    s = load_scenario("xarm7-os", scenarios_file=FILE, stop_time=1.0, kp=50.0)
    assert (s.arm, s.controller, s.n_samples) == ("xarm7", "os", 1000)
    assert s.value("kp") == 50.0 and s.value("base.mass") == 1e4          # [spatial_defaults] of the package
    assert np.array_equal(s.theta0, XARM7_Q0)
    with pytest.raises(ScenarioError, match="unknown scenario 'xarm7-os'"):
        load_scenario("xarm7-os")
    # the user's own [spatial_defaults], a URDF path relative to the file, a built-in name shadowed
    shutil.copy(XARM7, tmp_path / "robot.urdf")
    (tmp_path / "mine.toml").write_text(
        '[spatial_defaults]\ncontroller = "rns"\nstop_time = 2.0\n'
        '[scenarios.panda-rns]\narm = { urdf = "robot.urdf", root = "link_base", tip = "link_eef", '
        f'name = "xarm7", q0 = {XARM7_Q0} }}\n')
    s = load_scenario("panda-rns", scenarios_file=tmp_path / "mine.toml")
    assert (s.arm, s.stop_time, s.value("base.mass")) == ("xarm7", 2.0, 0.88556)     # no base.mass = 1e4 here
    (tmp_path / "bad.toml").write_text('[scenarios.x]\narm = { urdf = "nosuch.urdf", root = "a", tip = "b" }\n')
    with pytest.raises(ScenarioError, match="scenario 'x': URDF file not readable"):
        load_scenario("x", scenarios_file=tmp_path / "bad.toml")


# --------------------------------------------------------------------------- FMUs and runs

@pytest.mark.slow
def test_cli_build_urdf_makes_the_scenarios_fmus(arm_fmus, capsys):
    """`rnsfmu build --urdf` and the scenario's URDF table give the same arm: nothing is rebuilt."""
    from rnsfmu.cli import main
    stamps = {mid: (FMU_DIR / mid / "build.sha256").read_text() for mid in arm_fmus["xarm7"]}
    mtimes = {mid: p.stat().st_mtime_ns for mid, p in arm_fmus["xarm7"].items()}
    assert main(["build", "--platforms", "linux64", "--urdf", str(XARM7), "--root", "link_base", "--tip", "link_eef",
                 "--q0", ",".join(map(str, XARM7_Q0)), "--name", "xarm7", "--out", str(FMU_DIR.parent)]) == 0
    printed = capsys.readouterr().out.split()
    assert sorted(Path(p).name for p in printed) == sorted(f"{m}.fmu" for m in arm_fmus["xarm7"])
    assert set(arm_fmus["xarm7"]) == {"rnsfmu_xarm7_plant", "rnsfmu_xarm7_rns_controller",
                                      "rnsfmu_xarm7_os_controller", "rnsfmu_path"}
    assert {mid: (FMU_DIR / mid / "build.sha256").read_text() for mid in arm_fmus["xarm7"]} == stamps
    assert {mid: p.stat().st_mtime_ns for mid, p in arm_fmus["xarm7"].items()} == mtimes


@pytest.fixture(scope="module")
def runs(arm_fmus, tmp_path_factory):
    """scenario -> (scenario, Table) of its fmpy run (Gauss-Seidel), each run once."""
    out_dir = tmp_path_factory.mktemp("runs")
    out = {}
    for name in SCENARIOS:
        s = load_scenario(name, scenarios_file=FILE)
        out[name] = (s, engines.run_fmpy(s, out_dir, fmu_dir=FMU_DIR))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENARIOS)
def test_fmpy_run_tracks_like_the_panda(name, runs, record):
    s, table = runs[name]
    m = engines.metrics(table, s)
    record(f"{name} (fmpy)", {k: m[k] for k in list(TOL) + ["max_tau_ratio", "final_drift", "max_cond_position"]})
    assert m["finite"] == 1.0 and m["max_range_excess"] == 0.0 and m["max_tau_ratio"] < 1.0
    for key, tol in TOL.items():
        assert m[key] < tol, f"{name}: {key} = {m[key]:.3g} >= {tol:g}"
    assert table.raw.models["plant"] == f"rnsfmu_{s.arm}_plant"
    assert table.raw.models["controller"] == f"rnsfmu_{s.arm}_{s.controller}_controller"


@pytest.mark.slow
def test_the_fmus_equal_the_reference_simulation(runs, record):
    """The xArm7's RNS-C FMU run against the reference simulation of the same scenario (the Panda's 1e-9)."""
    s, table = runs["xarm7-rns"]
    ref = spatial_study.simulate(s, progress=False)
    assert table.columns == ref.columns and table.data.shape == ref.data.shape
    err = np.max(np.abs(table.data - ref.data), axis=0) / np.maximum(1.0, np.max(np.abs(ref.data), axis=0))
    record("xarm7-rns fmpy vs reference (relative to max(1, |column|))", {"worst": float(err.max())})
    assert err.max() < 1e-9, f"{ref.columns[int(np.argmax(err))]} differs by {err.max():.3g}"


@pytest.mark.slow
def test_without_redundancy_both_laws_prescribe_the_same_motion(runs, record):
    """UR5: with the 6x6 J (and M_Al) the joint acceleration of a given task acceleration is unique, so RNS-C
    and OS-C move the arm alike; they differ only through the force loop (RNS-C's consistent F_B uses the
    measured contact force, OS-C the reference), i.e. by the force error's effect."""
    (_, rns), (_, os_) = runs["ur5-rns"], runs["ur5-os"]
    d = float(np.max(np.abs(rns.group("theta") - os_.group("theta"))))
    record("ur5 RNS-C vs OS-C", {"max |theta_rns - theta_os| [rad]": d})
    assert d < 1e-4
    (_, xrns), (_, xos) = runs["xarm7-rns"], runs["xarm7-os"]
    assert float(np.max(np.abs(xrns.group("theta") - xos.group("theta")))) > 1e-2    # the 7th DOF: they differ


def _law_torques(arm: str, kind: str, **params) -> np.ndarray:
    from rnsfmu.families.spatial.scenarios import task_controller
    s = load_scenario(f"{arm}-{kind}", scenarios_file=FILE)
    ctrl = task_controller(s.arm, kind)
    c = np.array(s.c, dtype=float)
    for k, v in params.items():
        c[ctrl.names.index(k)] = v
    n = len(s.theta0)
    rng = np.random.default_rng(3)
    theta = np.asarray(s.theta0) + 0.05 * rng.standard_normal(n)
    theta_dot = 0.3 * rng.standard_normal(n)
    f = ctrl.function()
    tcp = np.array([s.value(f"surface.point_{a}") for a in "xyz"])
    tau = f(theta, theta_dot, 8.0, tcp + [0.01, 0.0, 0.0], [0.05, 0.02, 0.0], [0.1, -0.2, 0.0], 10.0,
            np.zeros(6), c, np.asarray(s.p))[0]
    return np.array(tau).ravel()


@pytest.mark.parametrize("kind, terms", [("rns", {"k_null": 2.0, "k_rl": 1.0}),
                                         ("os", {"k_null": 2.0, "kp_posture": 25.0, "gravity_joint_space": 0.0})])
def test_the_null_space_terms_vanish_on_a_6_joint_arm(kind, terms, record):
    """UR5: (21), (23) for RNS-C and (6), N^T g, the posture PD for OS-C change no torque; on the xArm7 they do."""
    base, with_terms = _law_torques("ur5", kind), _law_torques("ur5", kind, **terms)
    rel = float(np.max(np.abs(with_terms - base)) / np.max(np.abs(base)))
    xb, xt = _law_torques("xarm7", kind), _law_torques("xarm7", kind, **terms)
    record(f"{kind}: null-space terms' effect on tau (relative)", {"ur5": rel,
                                                                   "xarm7": float(np.max(np.abs(xt - xb)) / np.max(np.abs(xb)))})
    assert rel < 1e-12
    assert np.max(np.abs(xt - xb)) > 1e-5 * np.max(np.abs(xb))


def test_an_arm_of_5_joints_is_refused(tmp_path):
    (tmp_path / "five.toml").write_text(
        f'[scenarios.five]\narm = {{ urdf = "{UR5}", root = "base_link", tip = "wrist_2_link", name = "ur5_five", '
        f'q0 = {UR5_Q0[:5]} }}\n')
    with pytest.raises(ScenarioError, match="arm 'ur5_five' has 5 joints; the 6-D pose task .* needs at least 6"):
        load_scenario("five", scenarios_file=tmp_path / "five.toml")


@pytest.mark.slow
def test_cli_run_with_a_scenarios_file(arm_fmus, tmp_path, capsys):
    from rnsfmu.cli import main
    out = tmp_path / "out"
    assert main(["run", "ur5-os", "--scenarios-file", str(FILE), "--set", "stop_time=1.0", "--set", "kp=80",
                 "--out", str(out), "--no-progress"]) == 0
    m = json.loads((out / "ur5-os.json").read_text())
    assert m["finite"] == 1.0 and m["max_position_error"] < 1e-4
    assert len((out / "ur5-os.csv").read_text().splitlines()) == 1002         # header + 1001 rows
    assert main(["run", "ur5-os", "--out", str(out)]) == 2                     # not without the file
    assert "unknown scenario 'ur5-os'" in capsys.readouterr().err
    assert main(["run", "x.ssp", "--scenarios-file", str(FILE)]) == 2

