"""The scenario file, its resolution into numbers, its errors, and the CLI's error paths."""
import math

import numpy as np
import pytest

from rnsfmu import cli
from rnsfmu.metrics import Table
from rnsfmu.families.planar.study import record_columns
from rnsfmu.sampling import UnstableRun
from rnsfmu.families.planar.study import simulate
from rnsfmu.scenarios import ScenarioError, load_scenario, parse_assignment, plant_system, scenario_names

ALL = ["study1-os", "study1-rns", "study1-rns21", "study2-os", "study2-rns", "study1-os-90", "study1-rns-90",
       "study1-rns21-90"]


def test_all_named_scenarios_exist_and_resolve():
    assert sorted(scenario_names("planar")) == sorted(ALL)
    for name in ALL:
        s = load_scenario(name)
        assert s.stop_time == 6.0 and s.sampling_period == 1e-3 and s.substep == 1e-4
        assert s.n_samples == 6000 and s.n_substeps == 10 and s.delay is False
        assert s.controller == ("os" if "-os" in name else "rns")
        assert len(s.q) == len(s.plant_names) and len(s.c) == len(s.controller_names)
        assert len(s.w) == len(s.trajectory_names) and len(s.x0) == 6
        np.testing.assert_allclose(np.degrees(s.theta0), [-15, 60, 60])
        assert all(np.isfinite(v) for sec in s.parameters().values() for v in sec.values())
        with pytest.raises(ValueError):        # frozen numbers
            s.q[0] = 1.0


def test_study_contents():
    s = load_scenario("study1-rns21")
    assert s.value("k_rl") == 1.0 and s.value("k_null") == 0.0
    assert load_scenario("study1-rns").value("k_rl") == 0.0
    np.testing.assert_allclose(load_scenario("study1-os").w[:3], np.radians([0, 45, 0]))
    np.testing.assert_allclose(load_scenario("study1-rns-90").w[:3], np.radians([0, 90, 0]))
    assert load_scenario("study1-os").half_cycle_time == 3.0
    for name in ("study2-os", "study2-rns"):
        s = load_scenario(name)
        assert s.value("k_null") == 1.0
        np.testing.assert_array_equal(s.w[:3], 0.0)
        assert s.value("traj.f_peak") == 0.0
        # theta_dot(0) = (I - J^+ J)[10 10 10] at theta0
        plant = plant_system()
        J = np.array(plant.arm.functions()["J6"](s.theta0, s.p))[[0, 2], :]
        expected = (np.eye(3) - np.linalg.pinv(J) @ J) @ np.full(3, 10.0)
        np.testing.assert_allclose(s.theta_dot0, expected, atol=1e-12)
        assert np.linalg.norm(J @ s.theta_dot0) < 1e-12


def test_geometry_is_consistent():
    """The surface passes through the initial EE point; controller and trajectory follow the plant's surface."""
    s = load_scenario("study1-rns")
    assert s.value("plant.surface.centre_x") == pytest.approx(math.sqrt(2), abs=1e-12)
    assert s.value("plant.surface.centre_z") == pytest.approx(math.sqrt(2) + 0.5, abs=1e-12)
    for key in ("surface.centre_x", "surface.centre_z", "surface.radius"):
        assert s.value("controller." + key) == s.value("plant." + key)
    assert s.value("controller.surface.origin_angle") == pytest.approx(-math.pi / 2, abs=1e-12)
    assert s.value("traj.radius") == 0.5
    s2 = load_scenario("study1-rns", **{"surface.radius": 0.6})
    assert s2.value("controller.surface.radius") == 0.6 and s2.value("traj.radius") == 0.6
    assert s2.value("plant.surface.centre_z") == pytest.approx(math.sqrt(2) + 0.6, abs=1e-12)
    s3 = load_scenario("study1-rns", **{"controller.surface.radius": 0.55})   # model mismatch on purpose
    assert s3.value("controller.surface.radius") == 0.55 and s3.value("plant.surface.radius") == 0.5


def test_overrides_by_name():
    s = load_scenario("study1-rns", base__mass=100.0, kp=50, waypoints_deg=[0, 30, 0], stop_time=2.0,
                      **{"surface.stiffness": 1e4, "traj.f_peak": 5.0})
    assert s.value("base.mass") == 100.0 and s.value("kp") == 50.0 and s.value("surface.stiffness") == 1e4
    assert s.value("traj.f_peak") == 5.0 and s.n_samples == 2000
    np.testing.assert_allclose(s.w[:3], np.radians([0, 30, 0]))
    assert load_scenario("study1-rns", controller="os").controller == "os"
    assert load_scenario("study1-rns", delay=True).delay is True
    assert load_scenario("study1-rns", theta_dot0=[0.1, 0.2, 0.3]).theta_dot0.tolist() == [0.1, 0.2, 0.3]


def test_parse_assignment():
    assert parse_assignment("kp=50") == ("kp", 50.0)
    assert parse_assignment("delay=true") == ("delay", True)
    assert parse_assignment("waypoints_deg=0,90,0") == ("waypoints_deg", [0.0, 90.0, 0.0])
    assert parse_assignment("controller=os") == ("controller", "os")
    with pytest.raises(ScenarioError, match="NAME=VALUE"):
        parse_assignment("kp")


@pytest.mark.parametrize("kwargs, pattern", [
    ({"name": "study3"}, r"unknown scenario 'study3'; valid: study1-os, .*study2-rns"),
    ({"name": "study1-rns", "foo": 1.0}, r"unknown parameter 'foo'; valid names: .*kp.*base\.mass"),
    ({"name": "study1-os", "k_rl": 1.0}, r"unknown parameter 'k_rl'"),       # not an OS-C parameter
    ({"name": "study1-rns", "sampling_period": 0.0}, r"sampling_period must be > 0"),
    ({"name": "study1-rns", "sampling_period": -1e-3}, r"sampling_period must be > 0"),
    ({"name": "study1-rns", "substep": 3e-4}, r"does not divide the sampling period"),
    ({"name": "study1-rns", "substep": 0.0}, r"substep = 0.0 s is outside its valid range"),
    ({"name": "study1-rns", "stop_time": 6.0005}, r"not a multiple of the sampling period"),
    ({"name": "study1-rns", "controller": "pid"}, r"unknown controller 'pid'; valid: rns, os"),
    ({"name": "study1-rns", "theta_dot0": "spin"}, r"unknown rule 'spin'"),
    ({"name": "study1-rns", "durations": [3.0, 0.0]}, r"traj.duration2 = 0.0 s is outside"),
    ({"name": "study1-rns", "kp": "fast"}, r"expected a number"),
])
def test_clear_errors(kwargs, pattern):
    kwargs = dict(kwargs)
    with pytest.raises(ScenarioError, match=pattern):
        load_scenario(kwargs.pop("name"), **kwargs)


def test_substep_tolerance():
    """1e-3 / 1e-4 is not exactly 10 in floating point; 1e-9 relative is accepted, 1e-6 is not."""
    assert load_scenario("study1-rns", substep=1e-4 * (1 + 1e-12)).n_substeps == 10
    with pytest.raises(ScenarioError):
        load_scenario("study1-rns", substep=1e-4 * (1 + 1e-6))


def test_unstable_run_names_time_and_quantity():
    s = load_scenario("study1-rns", theta_dot0=[2000.0, 0.0, 0.0], stop_time=0.01)
    with pytest.raises(UnstableRun) as info:
        simulate(s, progress=False)
    exc = info.value
    assert exc.time == 0.0 and "theta_dot" in exc.quantity and "t = 0.0000 s" in str(exc)
    assert len(exc.table) == 1 and exc.table.columns == record_columns()


def test_csv_round_trip(tmp_path):
    s = load_scenario("study1-rns", stop_time=0.005)
    table = simulate(s, progress=False)
    assert len(table) == 6
    back = Table.read_csv(table.write_csv(tmp_path / "a.csv"))
    assert back.columns == table.columns
    np.testing.assert_array_equal(back.data, table.data)


# ------------------------------------------------------------------ CLI error paths

def test_cli_unknown_scenario(capsys, tmp_path):
    assert cli.main(["run", "nope", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unknown scenario 'nope'" in err and "`rnsfmu list`" in err


def test_cli_bad_set(capsys, tmp_path):
    assert cli.main(["run", "study1-rns", "--out", str(tmp_path), "--set", "nonsense=1"]) == 2
    assert "unknown parameter 'nonsense'" in capsys.readouterr().err
    assert cli.main(["run", "study1-rns", "--out", str(tmp_path), "--set", "kp"]) == 2
    assert "NAME=VALUE" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_cli_unstable_run_writes_partial_csv(capsys, tmp_path):
    rc = cli.main(["run", "study1-rns", "--engine", "reference", "--out", str(tmp_path), "--no-progress",
                   "--set", "theta_dot0=0,0,0", "--set", "kd=5000", "--set", "stop_time=1"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "unstable run at t =" in err
    table = Table.read_csv(tmp_path / "study1-rns.partial.csv")
    assert 1 <= len(table) < 1001 and table.columns == record_columns()
    assert not (tmp_path / "study1-rns.json").exists()


def test_cli_fmu_error_names_component_and_time(capsys, tmp_path, fmus):
    """Through the FMUs (default engine fmpy) the same divergence ends in the plant's fmi2Error: the message
    names the component and the time, the rows before it are written, no metrics."""
    rc = cli.main(["run", "study1-rns", "--out", str(tmp_path), "--no-progress",
                   "--set", "theta_dot0=0,0,0", "--set", "kd=5000", "--set", "stop_time=1"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "component 'plant'" in err and "fmi2Error at t = " in err
    table = Table.read_csv(tmp_path / "study1-rns.partial.csv")
    assert 1 <= len(table) < 1001
    assert not (tmp_path / "study1-rns.json").exists()


def test_cli_run_writes_csv_and_json(tmp_path, capsys):
    import json
    assert cli.main(["run", "study1-os", "--out", str(tmp_path), "--no-progress", "--set", "stop_time=0.2"]) == 0
    table = Table.read_csv(tmp_path / "study1-os.csv")
    assert len(table) == 201 and table["t"][-1] == pytest.approx(0.2)
    metrics = json.loads((tmp_path / "study1-os.json").read_text())
    assert {"peak_qd_norm", "residual_qd_norm", "max_abs_tau"} <= set(metrics)
    assert all(isinstance(v, float) for k, v in metrics.items() if k not in ("max_force_error_after_1s",
                                                                            "half_cycle_qd_norm",
                                                                            "kinetic_energy_half_cycle"))
    assert metrics["max_force_error_after_1s"] is None       # a 0.2 s run has no samples after 1 s: null


def test_cli_offers_the_three_engines():
    assert set(cli.ENGINES) == {"reference", "fmpy", "libcosim"} and cli.DEFAULT_ENGINE == "fmpy"
    args = cli.build_parser().parse_args(["run", "study1-rns", "--engine", "libcosim"])
    assert args.engine == "libcosim"
