"""The CLI for its user (issue 12 items 2, 3, 5): where the FMUs are built and when it says so, progress bars,
`rnsfmu list` / `rnsfmu params`, the provenance and units beside a run's numbers, and the overwrite rule."""
import datetime
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from rnsfmu import cli, engines
from rnsfmu.metrics import Table, column_unit, figure_unit
from rnsfmu.scenarios import ScenarioError, load_scenario, parse_assignment, scenario_names

SHORT = ["--set", "stop_time=0.05"]


def _copy_fmus(fmus: dict, dest: Path) -> Path:
    """The session's planar FMUs (with their build stamps) in a fresh build folder ``dest``/fmus."""
    fmu_dir = dest / "fmus"
    fmu_dir.mkdir(parents=True)
    for path in fmus.values():
        shutil.copytree(path.parent / path.stem, fmu_dir / path.stem)
        shutil.copy(path, fmu_dir / path.name)
    return fmu_dir


# ------------------------------------------------------------------ where the FMUs go

def test_build_dir_rule(monkeypatch, tmp_path):
    """--build-dir, else $RNSFMU_BUILD_DIR, else the user cache ($XDG_CACHE_HOME/rnsfmu, ~/.cache/rnsfmu)."""
    monkeypatch.setenv("RNSFMU_BUILD_DIR", str(tmp_path / "env"))
    assert engines.build_dir(tmp_path / "flag") == tmp_path / "flag"
    assert engines.build_dir() == tmp_path / "env"
    monkeypatch.delenv("RNSFMU_BUILD_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert engines.build_dir() == tmp_path / "xdg" / "rnsfmu"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/path")          # invalid by the XDG spec: ignored
    assert engines.build_dir() == Path.home() / ".cache" / "rnsfmu"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert engines.build_dir() == Path.home() / ".cache" / "rnsfmu"


def test_the_tests_build_into_the_repository():
    """conftest.py sets RNSFMU_BUILD_DIR to the repository's build/: `rnsfmu build` writes where FMU_DIR is."""
    from conftest import FMU_DIR
    assert engines.build_dir() / "fmus" == FMU_DIR
    args = cli.build_parser().parse_args(["build"])
    assert args.out / "fmus" == FMU_DIR
    assert cli.build_parser().parse_args(["build", "--build-dir", "elsewhere"]).out == Path("elsewhere")
    for command in (["run", "study1-rns"], ["report"], ["bench"]):
        assert cli.build_parser().parse_args(command + ["--build-dir", "d"]).build_dir == Path("d")


def test_run_says_when_it_builds_and_keeps_building_out_of_the_timing(fmus, tmp_path, capsys):
    """Nothing is said when every FMU is up to date; one stale FMU: "building ID into DIR" on stderr, only for
    it; the run's seconds (printed and in the provenance) exclude the build."""
    fmu_dir = _copy_fmus(fmus, tmp_path / "cache")
    out = tmp_path / "out"
    assert cli.main(["run", "study1-rns", "--build-dir", str(tmp_path / "cache"), "--out", str(out / "a"),
                     "--no-progress"] + SHORT) == 0
    assert "building" not in capsys.readouterr().err
    meta = json.loads((out / "a" / "study1-rns.meta.json").read_text())["provenance"]
    assert meta["fmus_built"] == [] and meta["fmu_dir"] == str(fmu_dir.resolve())

    (fmu_dir / "rnsfmu_trajectory" / "build.sha256").write_text("stale\n")
    assert cli.main(["run", "study1-rns", "--build-dir", str(tmp_path / "cache"), "--out", str(out / "b"),
                     "--no-progress"] + SHORT) == 0
    captured = capsys.readouterr()
    assert [ln for ln in captured.err.splitlines() if "build" in ln] == [
        f"building rnsfmu_trajectory into {fmu_dir}"]
    meta = json.loads((out / "b" / "study1-rns.meta.json").read_text())["provenance"]
    assert meta["fmus_built"] == ["rnsfmu_trajectory"]
    assert meta["run_seconds"] < meta["build_seconds"]
    printed = float(captured.out.strip().splitlines()[-1].rsplit("(", 1)[1].split()[0])
    assert printed == pytest.approx(meta["run_seconds"], abs=0.051)
    assert engines.ensure_fmus(load_scenario("study1-rns"), fmu_dir) == []      # all up to date now


# ------------------------------------------------------------------ progress bars

class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_progress_bar_only_on_a_terminal():
    from rnsfmu.progress import Progress
    plain = io.StringIO()
    with Progress(10, label="study1-rns", stream=plain, delay=0.0) as bar:
        for k in range(10):
            bar.update(k + 1)
    assert plain.getvalue() == "" and not bar.enabled
    term = _Terminal()
    with Progress(10, label="study1-rns", stream=term, delay=0.0) as bar:
        for k in range(10):
            bar.update(k + 1)
        bar.update(99)                                   # clamped to the total
    assert "study1-rns" in term.getvalue() and "10/10" in term.getvalue()
    off = _Terminal()
    with Progress(10, label="x", stream=off, enabled=False) as bar:
        bar.update(5)
    assert off.getvalue() == ""


# ------------------------------------------------------------------ list, params

def test_list_groups_the_scenarios(capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    planar, spatial = out.split("spatial (")
    for name in scenario_names("planar"):
        assert f"  {name} " in planar and load_scenario(name).description in planar
    for name in scenario_names("spatial"):
        assert f"  {name} " in spatial
    assert "rnsfmu params SCENARIO" in out


def test_help_points_to_list_and_params(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = capsys.readouterr().out
    assert "rnsfmu list" in out and "rnsfmu params SCENARIO" in out
    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    assert "rnsfmu params SCENARIO" in capsys.readouterr().out


def _accepted_names(name) -> set[str]:
    """The names the resolution itself lists as valid (its error message on an unknown one)."""
    with pytest.raises(ScenarioError) as err:
        load_scenario(name, no_such_parameter=1.0)
    text = str(err.value).split("valid names: ", 1)[1]
    names = set()
    for part in text.split("; "):
        label, _, listed = part.partition(": ")
        if label == "model.NAME for":
            names |= {f"model.{n}" for n in listed.split(", ")}
        else:
            names |= set(listed.split(", "))
    return names


def _value_text(row):
    return "a test run" if row.name == "description" else row.default


def _route(name, key, value):
    """What `--set key=value` does first: route the name into the scenario's tables (ScenarioError if unknown)."""
    from rnsfmu import scenarios
    from rnsfmu.families.spatial import scenarios as spatial_scenarios
    data = scenarios.scenario_tables()
    if scenarios.scenario_family(name) == "spatial":
        return spatial_scenarios.apply_overrides(scenarios.merge(data["spatial_defaults"], data["scenarios"][name]),
                                        {key: value})
    return scenarios.apply_overrides(scenarios.merge(data["defaults"], data["scenarios"][name]), {key: value})


def _same(s, base):
    for vec in ("q", "c", "w", "p", "theta0", "theta_dot0"):
        assert np.allclose(getattr(s, vec), getattr(base, vec), rtol=1e-11, atol=1e-11), vec
    assert (s.stop_time, s.sampling_period, s.substep, s.delay, s.controller, s.arm) == (
        base.stop_time, base.sampling_period, base.substep, base.delay, base.controller, base.arm)


@pytest.mark.parametrize("name", ["study1-rns", "study2-os", "panda-rns21"])
def test_params_lists_exactly_what_set_accepts(name, capsys):
    """The listed names (with their aliases) are the names the resolution accepts, and no other; each takes
    `--set NAME=<its default>`; all of them at once resolve to the scenario itself (so the defaults are right)."""
    rows = cli.settable(name)
    base = load_scenario(name)
    listed = {r.name for r in rows} | {a for r in rows for a in r.aliases}
    assert len({r.name for r in rows}) == len(rows)                 # each name once
    assert listed == _accepted_names(name)
    batch = {}
    for row in rows:
        assert row.group in cli.PARAM_GROUPS and isinstance(row.unit, str)
        if not row.cli:                                           # only in a scenarios file (path segments)
            with pytest.raises(ScenarioError):
                load_scenario(name, **dict([parse_assignment(f"{row.name}=1")]))
            continue
        for spelling in (row.name,) + row.aliases:
            key, value = parse_assignment(f"{spelling}={_value_text(row)}")
            _route(name, key, value)
        if row.group == "sensor":           # a sensor name at its default adds the (pass-through) sensor FMU
            assert "sensor" in load_scenario(name, **{row.name: parse_assignment(f"x={row.default}")[1]}).settings
            continue
        if row.name != "theta0_deg" or base.family == "planar":     # spatial: theta0 or theta0_deg, not both
            batch[row.name] = parse_assignment(f"{row.name}={_value_text(row)}")[1]
    _same(load_scenario(name, **batch), base)
    if base.family == "spatial":
        theta0_deg = next(r for r in rows if r.name == "theta0_deg").default
        _same(load_scenario(name, theta0_deg=parse_assignment(f"x={theta0_deg}")[1]), base)
    for row in [r for r in rows if r.group in ("run settings", "trajectory", "path")][:12]:   # a few one by one
        if row.cli:
            _same(load_scenario(name, **dict([parse_assignment(f"{row.name}={_value_text(row)}")])), base)
    for bad in ("nonsense", "model.kp", "traj.nonsense"):
        assert bad not in listed
        with pytest.raises(ScenarioError, match="unknown parameter"):
            load_scenario(name, **{bad: 1.0})
    assert cli.main(["params", name]) == 0
    out = capsys.readouterr().out
    for row in rows:
        assert f"  {row.name}" in out
    groups = {"arm", "surface/plant", "controller", "run settings", "model"} | (
        {"path"} if base.family == "spatial" else {"trajectory"})
    assert all(f"\n{g}:" in out for g in groups)


def test_params_of_the_other_law_and_unknown_scenario(capsys):
    names = {r.name for r in cli.settable("study1-rns", overrides={"controller": "os"})}
    assert "k_rl" not in names and "kp" in names
    assert cli.main(["params", "no-such"]) == 2
    assert "unknown scenario" in capsys.readouterr().err


# ------------------------------------------------------------------ provenance and units

def test_run_records_provenance_and_units(fmus, tmp_path, capsys):
    """NAME.meta.json beside the CSV and the figures: scenario, engine, overrides, version, the GUIDs of the FMUs
    that ran, the UTC date, the unit of every column and figure; the CSV stays readable by Table.read_csv."""
    from fmpy import read_model_description
    out = tmp_path / "out"
    assert cli.main(["run", "study1-os", "--out", str(out), "--no-progress", "--set", "stop_time=0.2",
                     "--set", "kp=90"]) == 0
    table = Table.read_csv(out / "study1-os.csv")
    figures = json.loads((out / "study1-os.json").read_text())
    meta = json.loads((out / "study1-os.meta.json").read_text())
    prov = meta["provenance"]
    assert prov["scenario"] == prov["name"] == "study1-os" and prov["engine"] == "fmpy"
    assert prov["algorithm"] == "gauss-seidel" and prov["overrides"] == {"stop_time": 0.2, "kp": 90.0}
    assert prov["rnsfmu_version"] == cli.package_version() and prov["error"] is None
    date = datetime.datetime.fromisoformat(prov["date"])
    assert date.utcoffset() == datetime.timedelta(0)
    assert abs((datetime.datetime.now(datetime.timezone.utc) - date).total_seconds()) < 600
    assert set(prov["fmus"]) == {"plant", "controller", "trajectory"}
    for comp, entry in prov["fmus"].items():
        md = read_model_description(str(fmus[entry["model_identifier"]]))
        assert entry["guid"] == md.guid
    assert prov["fmus"]["controller"]["model_identifier"] == "rnsfmu_os_controller"
    assert list(meta["columns"]) == table.columns and None not in meta["columns"].values()
    assert meta["columns"]["t"] == "s" and meta["columns"]["tau[1]"] == "N.m"
    assert set(meta["units"]) == set(figures) and None not in meta["units"].values()
    assert meta["units"]["peak_qd_norm"] == "rad/s"


def test_reference_and_spatial_runs_have_units(tmp_path):
    """The reference engine records no FMUs; a spatial run's figures and columns all have units."""
    out = tmp_path / "out"
    assert cli.main(["run", "panda-rns21", "--engine", "reference", "--out", str(out), "--no-progress"]
                    + SHORT) == 0
    meta = json.loads((out / "panda-rns21.meta.json").read_text())
    assert meta["provenance"]["fmus"] == {} and meta["provenance"]["family"] == "spatial"
    assert meta["provenance"]["algorithm"] == "reference"
    assert None not in meta["units"].values() and None not in meta["columns"].values()
    assert set(meta["units"]) == set(json.loads((out / "panda-rns21.json").read_text()))
    assert figure_unit("qd_norm_3") == "rad/s" and figure_unit("no_such_figure") is None
    assert column_unit("F_B_moment_y") == "N.m" and column_unit("no_such_column") is None


# ------------------------------------------------------------------ the overwrite rule

def test_set_without_out_gets_a_suffix(tmp_path, monkeypatch, capsys):
    """`--set` without `--out`: the files are NAME@NAME=VALUE... in results/; the baseline's stay as they were."""
    monkeypatch.chdir(tmp_path)
    assert cli.main(["run", "study1-rns", "--engine", "reference", "--no-progress", "--set", "stop_time=0.05"]) == 0
    baseline = (tmp_path / "results" / "study1-rns@stop_time=0.05.csv").read_bytes()
    assert cli.main(["run", "study1-rns", "--engine", "reference", "--no-progress", "--set", "stop_time=0.05",
                     "--set", "kp=50"]) == 0
    stem = tmp_path / "results" / "study1-rns@stop_time=0.05@kp=50"
    assert {p.name for p in (tmp_path / "results").iterdir() if p.is_file()} == {
        "study1-rns@stop_time=0.05.csv", "study1-rns@stop_time=0.05.json", "study1-rns@stop_time=0.05.meta.json",
        stem.name + ".csv", stem.name + ".json", stem.name + ".meta.json"}
    assert (tmp_path / "results" / "study1-rns@stop_time=0.05.csv").read_bytes() == baseline
    assert f"wrote results/{stem.name}.csv" in capsys.readouterr().out
    meta = json.loads(Path(str(stem) + ".meta.json").read_text())["provenance"]
    assert meta["scenario"] == "study1-rns" and meta["name"] == stem.name


def test_override_suffix_is_a_file_name():
    assert cli.override_suffix(["kp=50"]) == "@kp=50"
    assert cli.override_suffix(["model__base.mass=10", "q_posture[1] = 0.5", "waypoints_deg=0,90,0"]) == \
        "@model.base.mass=10@q_posture_1_=0.5@waypoints_deg=0,90,0"
    assert cli.override_suffix(["description=a/b c"]) == "@description=a_b_c"
    long = cli.override_suffix([f"seg{k}.duration=1.5" for k in range(1, 20)])
    assert len(long) <= cli.SUFFIX_MAX and "~" in long
    assert long != cli.override_suffix([f"seg{k}.duration=1.5" for k in range(1, 19)])


def test_explicit_out_never_overwrites_a_run_with_other_overrides(tmp_path, capsys):
    out = tmp_path / "out"
    base = ["run", "study1-rns", "--engine", "reference", "--no-progress", "--out", str(out)]
    assert cli.main(base + SHORT) == 0
    before = (out / "study1-rns.csv").read_bytes()
    capsys.readouterr()
    assert cli.main(base + SHORT + ["--set", "kp=50"]) == 2
    assert "holds a run with overrides stop_time=0.05; this one has stop_time=0.05, kp=50" in capsys.readouterr().err
    assert (out / "study1-rns.csv").read_bytes() == before
    assert cli.main(base + ["--set", "stop_time=0.05"]) == 0              # the same overrides: a rerun
    (tmp_path / "old").mkdir()
    shutil.copy(out / "study1-rns.csv", tmp_path / "old" / "study1-rns.csv")   # old results: no sidecar, a baseline
    assert cli.main(base[:-1] + [str(tmp_path / "old")] + SHORT) == 2
    assert "overrides none (the baseline)" in capsys.readouterr().err


def test_report_with_set_needs_out(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["report", "--engine", "reference", "--scenarios", "study1-rns", "--set", "stop_time=0.05",
                     "--no-plots", "--no-progress"]) == 2
    assert "give --out DIR" in capsys.readouterr().err
    assert not (tmp_path / "results").exists()


# ------------------------------------------------------------------ small but visible (item 8)
def test_controller_surface_defaults_equal_the_plants_exactly(fmus):
    """The controller FMUs' surface.centre_* start values are the plant's, to the last digit (no rounding), so a
    stand-alone controller at its default inputs (theta = theta0) sees the EE exactly at the arc's start, x = 0."""
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave
    from fmpy import extract
    plant = {v.name: float(v.start) for v in read_model_description(str(fmus["rnsfmu_plant"])).modelVariables
             if v.name.startswith("surface.centre")}
    assert len(plant) == 2
    for kind in ("rns", "os"):
        path = fmus[f"rnsfmu_{kind}_controller"]
        md = read_model_description(str(path))
        ctrl = {v.name: float(v.start) for v in md.modelVariables if v.name.startswith("surface.centre")}
        assert ctrl == plant
        unzip = extract(str(path))
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                        instanceName="alone")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        vr = {v.name: v.valueReference for v in md.modelVariables}
        x = fmu.getReal([vr["x"]])[0]
        fmu.terminate()
        fmu.freeInstance()
        shutil.rmtree(unzip, ignore_errors=True)
        assert abs(x) < 1e-12, f"{kind}: stand-alone controller sees x = {x} m at theta0"


@pytest.mark.skipif(shutil.which("make") is None or shutil.which("cc") is None, reason="needs make and cc")
@pytest.mark.parametrize("kind", ["rns", "os"])
def test_export_c_example_shows_the_law_working(kind, tmp_path, capsys):
    """`rnsfmu export-c`'s example evaluates the law where it has work to do: torques of N.m, not round-off."""
    import subprocess
    assert cli.main(["export-c", kind, str(tmp_path)]) == 0
    assert "f_meas = 8 N" in (tmp_path / "main.c").read_text()
    subprocess.run(["make"], cwd=tmp_path, check=True, capture_output=True)
    out = subprocess.run([str(tmp_path / "example")], check=True, capture_output=True, text=True).stdout
    tau = np.array([float(line.split("=")[1]) for line in out.strip().splitlines()])
    assert tau.shape == (3,) and np.max(np.abs(tau)) > 1.0, out
