"""rnsfmu sweep (issue 11): SPEC parsing, the design, the .ssv overlay, Dask runs = single runs, resume, statuses.

The sweeps here are small (a handful of 6 s planar runs, ~0.15 s each) through a 2-worker LocalCluster."""
import json
import math
from pathlib import Path

import numpy as np
import pytest

from rnsfmu import cli, engines
from rnsfmu.scenarios import ScenarioError, load_scenario
from rnsfmu.sweep import (DIVERGE_QD, SweepError, design, parse_spec, parse_vary, read_rows, sweep, tasks,
                          write_csv)


def _metrics(scenario, overrides):
    s = load_scenario(scenario, **overrides)
    return engines.metrics(engines.run_fmpy(s), s)


# --------------------------------------------------------------------------- SPEC, NAME, design (no FMU)

def test_spec_values():
    rel = parse_spec("rel:0.2")
    assert rel.sample(0.0, 10.0) == pytest.approx(8.0) and rel.sample(1.0, 10.0) == pytest.approx(12.0)
    assert rel.sample(0.5, 10.0) == pytest.approx(10.0)
    assert parse_spec("abs:0.5").sample(0.0, 2.0) == pytest.approx(1.5)
    assert parse_spec("lin:1..3").sample(0.25, None) == pytest.approx(1.5)
    lg = parse_spec("log:1e4..1e6")
    assert lg.sample(0.5, None) == pytest.approx(1e5) and lg.sample(0.0, None) == pytest.approx(1e4)
    lst = parse_spec("[1, 2, 4]")
    assert [lst.sample(u, None) for u in (0.0, 0.34, 0.99)] == [1.0, 2.0, 4.0]
    assert parse_spec("[true,false]").values == (True, False)
    assert parse_spec("2.5").values == (2.5,)


@pytest.mark.parametrize("text", ["rel:", "rel:-0.1", "log:0..1", "lin:3..1", "foo:1", "[]", "1..2", "abc",
                                  "log:1e4-1e6", "rel:nan"])
def test_bad_spec_is_one_line(text):
    with pytest.raises(SweepError) as err:
        parse_spec(text)
    msg = str(err.value)
    assert "\n" not in msg and text.strip() in msg


def test_names_globs_ties_and_the_model_convention():
    dims = parse_vary(["link*.mass=rel:0.1", "link*.{iyy,izz}=rel:0.1", "surface.stiffness=log:1e4..1e5",
                       "plant.link1.com_x=abs:0.01", "sampling_period=[0.001,0.002]"], "study1-rns")
    names = [d.names for d in dims]
    # an arm parameter is the controller's model; the plant keeps the true value
    assert names[:3] == [("model.link1.mass",), ("model.link2.mass",), ("model.link3.mass",)]
    assert names[3:6] == [("model.link1.iyy", "model.link1.izz"), ("model.link2.iyy", "model.link2.izz"),
                          ("model.link3.iyy", "model.link3.izz")]
    assert names[6:] == [("surface.stiffness",), ("plant.link1.com_x",), ("sampling_period",)]
    ts = tasks(["study1-rns"], ["link*.mass=rel:0.1", "link*.{iyy,izz}=rel:0.1", "surface.stiffness=log:1e4..1e5",
                                "plant.link1.com_x=abs:0.01", "sampling_period=[0.001,0.002]"], 7, 3)
    assert len(ts) == 7
    for t in ts:
        assert t.overrides["model.link1.iyy"] == t.overrides["model.link1.izz"] != 0.83  # tied, perturbed
        assert abs(t.overrides["model.link2.mass"] / 10.0 - 1) <= 0.1 + 1e-12
        s = load_scenario("study1-rns", **t.overrides)
        assert s.q[s.plant_names.index("link2.mass")] == 10.0                # the plant's: true
        assert s.p[s.plant_names.index("link2.mass")] == t.overrides["model.link2.mass"]
        assert s.fmu_values()["controller"]["link2.mass"] == t.overrides["model.link2.mass"]
        assert s.fmu_values()["plant"]["link2.mass"] == 10.0


@pytest.mark.parametrize("item, expect", [("link*.nosuch=rel:0.1", "no parameter of scenario"),
                                          ("nonsense=1", "no parameter of scenario"),
                                          ("kp", "NAME=SPEC"), ("kp=rel:x", "not a number"),
                                          ("link*.{iyy}=rel:0.1", "two or more")])
def test_bad_names_list_the_valid_ones(item, expect):
    with pytest.raises(SweepError) as err:
        parse_vary([item], "study1-os")
    msg = str(err.value)
    assert expect in msg and "\n" not in msg
    if "no parameter" in msg:
        assert "surface.stiffness" in msg and "link2.mass (= model.link2.mass)" in msg and "kp" in msg


def test_cli_bad_spec_and_name_exit_2(capsys, tmp_path):
    for item in ("link*.mass=rel:-1", "no_such=rel:0.1"):
        assert cli.main(["sweep", "study1-os", "--vary", item, "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("rnsfmu sweep:") and len(err.splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_latin_hypercube_and_grid():
    dims = parse_vary(["link1.mass=rel:0.2", "surface.stiffness=log:1e4..1e6"], "study1-os")
    u = design(dims, 10, seed=5)
    assert u.shape == (10, 2)
    for j in range(2):                       # one point in each of the 10 strata of every dimension
        assert sorted(np.floor(u[:, j] * 10).astype(int)) == list(range(10))
    assert np.array_equal(u, design(dims, 10, seed=5)) and not np.array_equal(u, design(dims, 10, seed=6))
    g = design(parse_vary(["kp=[50,100,200]", "link1.mass=rel:0.1"], "study1-os"), 2, 0, "grid")
    assert g.shape == (6, 2)
    ts = tasks(["study1-os", "study1-rns"], ["kp=[50,100,200]", "link1.mass=rel:0.1"], 2, 0, "grid")
    vals = {(t.overrides["kp"], round(t.overrides["model.link1.mass"], 9)) for t in ts if t.scenario == "study1-os"}
    assert vals == {(k, m) for k in (50.0, 100.0, 200.0) for m in (9.0, 11.0)}
    assert len({t.run_id for t in ts}) == 12
    lhs = tasks(["study1-os", "study1-rns", "panda-os"], ["link*.mass=rel:0.1"], 4, 0)
    pts = {sc: [t.overrides for t in lhs if t.scenario == sc] for sc in ("study1-os", "study1-rns", "panda-os")}
    assert pts["study1-os"] == pts["study1-rns"]                         # the same points for both laws
    assert len(pts["panda-os"]) == 4 and len(pts["panda-os"][0]) == 7    # a Panda has 7 links


# --------------------------------------------------------------------------- runs through Dask

@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "small"
    vary = ["link*.mass=rel:0.2", "surface.stiffness=log:2e4..1e5", "delay=[false,true]"]
    summary = sweep(["study1-os", "study1-rns"], vary, out, samples=2, seed=1, workers=2, label="small",
                    progress=False)
    return out, vary, summary


def test_sweep_equals_single_runs(small):
    """Each row of a 2-worker LocalCluster sweep (4 runs, the .ssv overlay on one .ssp) has the figures of the same
    run made alone (its own .ssp packed with those values, engines.run_fmpy)."""
    out, vary, summary = small
    rows = read_rows(out)
    assert summary["new"] == 4 and len(rows) == 4 and {r["status"] for r in rows} == {"ok"}
    assert {r["scenario"] for r in rows} == {"study1-os", "study1-rns"}
    assert len({r["worker"] for r in rows}) >= 1
    delays = set()
    for r in rows:
        ov = {k: r[k] for k in r["varied"].split(",")}
        delays.add(ov["delay"])
        assert ov["model.link2.mass"] != 10.0
        alone = _metrics(r["scenario"], ov)
        for k, v in alone.items():
            assert r[k] == pytest.approx(v, rel=1e-12, abs=1e-15), (r["scenario"], k)
    assert delays == {True, False}
    # and the model error matters: the same scenario without it has other figures
    base = _metrics("study1-os", {})
    r = next(r for r in rows if r["scenario"] == "study1-os")
    assert r["max_tangential_error"] != pytest.approx(base["max_tangential_error"], rel=1e-6)


def test_sweep_on_a_running_scheduler(small, tmp_path):
    """--scheduler ADDRESS: the archives go to the workers by Client.scatter (no shared files needed); the rows
    are those of the LocalCluster sweep, run for run."""
    from dask.distributed import LocalCluster
    out, vary, _ = small
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        summary = sweep(["study1-os", "study1-rns"], vary, tmp_path / "remote", samples=2, seed=1, label="small",
                        scheduler=cluster.scheduler_address, progress=False)
    assert summary["new"] == 4 and summary["workers"] == 1
    mine = {r["run_id"]: r for r in read_rows(out)}
    rows = read_rows(tmp_path / "remote")
    assert {r["run_id"] for r in rows} == set(mine)
    for r in rows:
        for k, v in mine[r["run_id"]].items():
            if k not in ("run_seconds", "run_cpu_seconds", "worker", "ssp", "sweep_folder"):   # ssp: the packing's hash
                assert r[k] == v or (isinstance(v, float) and math.isnan(v) and math.isnan(r[k])), k


def test_table_columns_and_csv(small):
    out, vary, summary = small
    import csv
    with open(out / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4
    for col in ("run_id", "scenario", "law", "status", "message", "model.link1.mass", "err:model.link1.mass",
                "surface.stiffness", "delay", "peak_qd_norm", "residual_qd_norm", "max_tangential_error",
                "max_force_error", "run_seconds"):
        assert col in rows[0]
    for r in rows:
        err = float(r["err:model.link1.mass"])
        assert err == pytest.approx(float(r["model.link1.mass"]) / 10.0 - 1) and abs(err) <= 0.2
        assert r["law"] == r["scenario"].split("-")[1]
    lines = (out / "sweeps.jsonl").read_text().splitlines()
    assert json.loads(lines[-1])["runs"] == 4


def test_resume_loses_and_duplicates_nothing(tmp_path):
    """A sweep stopped after 2 of 5 runs (and a torn last line, as a kill mid-write leaves) resumes: the rerun runs
    exactly the 3 missing ones; a third run runs nothing; every run id once."""
    out = tmp_path / "resume"
    args = (["study1-os"], ["link*.mass=rel:0.1", "kp=lin:80..120"], out)
    first = sweep(*args, samples=5, seed=2, workers=2, progress=False, limit=2)
    assert first["new"] == 2 and len(read_rows(out)) == 2
    with open(out / "runs.jsonl", "a") as f:          # a kill in the middle of a write
        f.write('{"run_id": "torn", "scen')
    second = sweep(*args, samples=5, seed=2, workers=2, progress=False)
    assert second["done_before"] == 2 and second["new"] == 3
    rows = read_rows(out)
    ids = [r["run_id"] for r in rows]
    assert len(ids) == 5 == len(set(ids)) and "torn" not in ids
    assert sorted(ids) == sorted(t.run_id for t in tasks(["study1-os"], args[1], 5, 2))
    assert all(line.strip() and json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines())
    third = sweep(*args, samples=5, seed=2, workers=2, progress=False)
    assert third["new"] == 0 and third["done_before"] == 5 and len(read_rows(out)) == 5
    import csv
    with open(write_csv(out), newline="") as f:
        assert len(list(csv.DictReader(f))) == 5


def test_diverged_fmi_error_and_invalid_runs_are_recorded(tmp_path):
    """kp = 1e6 diverges (|theta_dot| grows past DIVERGE_QD, then the plant FMU reports a non-finite state); a
    controller model with a massless, inertia-free last link at its joint makes M singular: the controller FMU
    returns fmi2Error at t = 0 (a non-finite torque); an inertia off the triangle inequality is refused by the
    scenario. The other runs of the sweep are unaffected."""
    out = tmp_path / "bad"
    vary = ["kp=[100,1e6]", "link3.com_x=[0.5,0.0]", "link3.{ixx,iyy,izz}=[0.83,0.0]", "link2.iyy=[0.83,5.0]"]
    sweep(["study1-os"], vary, out, samples=1, seed=0, workers=2, kind="grid", progress=False)
    rows = read_rows(out)
    assert len(rows) == 16

    def one(kp, cx, ii, iyy):
        return next(r for r in rows if (r["kp"], r["model.link3.com_x"], r["model.link3.iyy"], r["model.link2.iyy"])
                    == (kp, cx, ii, iyy))
    ok = one(100.0, 0.5, 0.83, 0.83)
    assert ok["status"] == "ok" and ok["message"] == "" and ok["peak_qd_norm"] < DIVERGE_QD
    div = one(1e6, 0.5, 0.83, 0.83)
    assert div["status"] == "diverged" and "theta_dot" in div["message"] and "\n" not in div["message"]
    bad = one(100.0, 0.0, 0.0, 0.83)
    assert bad["status"] == "fmi_error", bad
    assert "controller" in bad["message"] and "non-finite" in bad["message"] and bad["t_fail"] == 0.0
    inv = one(100.0, 0.5, 0.83, 5.0)
    assert inv["status"] == "invalid" and "triangle inequality" in inv["message"]
    assert all(math.isnan(r.get("peak_qd_norm", math.nan)) for r in rows if r["status"] in ("fmi_error", "invalid"))


def test_sweep_report_writes_table_and_png(small, tmp_path):
    out, _, _ = small
    assert cli.main(["sweep-report", str(out), "--out", str(tmp_path / "rep")]) == 0
    text = (tmp_path / "rep" / "robustness.md").read_text()
    assert "| scenario |" in text and "study1-os" in text and "study1-rns" in text and "peak" in text
    png = tmp_path / "rep" / "small.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert cli.main(["sweep-report", str(tmp_path / "nothing")]) == 2
    # the paired comparison: OS-C / RNS-C at the same point of the design, as the rows give it
    from rnsfmu.sweep_report import paired
    assert "OS-C / RNS-C at the same points" in text
    rows = read_rows(out)
    recs = paired(rows)
    assert sum(r["pairs"] for r in recs) == 2
    for rec in recs:
        os_ = next(r for r in rows if r["law"] == "os" and r["surface.stiffness"] == rec["x"])
        rns = next(r for r in rows if r["law"] == "rns" and r["sample"] == os_["sample"])
        assert rns["surface.stiffness"] == os_["surface.stiffness"]
        ratio, share = rec["figures"]["max_tangential_error"]
        assert ratio == pytest.approx(os_["max_tangential_error"] / rns["max_tangential_error"])
        assert share == float(ratio > 1)


def test_model_override_reaches_only_the_controller():
    """model.NAME in a planar scenario: the controller's p changes, the plant's q does not; the reference simulation
    refuses it; params lists it."""
    s = load_scenario("study1-rns", **{"model.link1.com_x": 0.6})
    i = s.plant_names.index("link1.com_x")
    assert s.p[i] == 0.6 and s.q[i] == 0.5 and s.model is not None
    assert load_scenario("study1-rns", **{"model.link1.com_x": 0.5}).model is None
    with pytest.raises(ScenarioError, match="unknown parameter"):
        load_scenario("study1-rns", **{"model.surface.radius": 1.0})
    from rnsfmu.families.planar.study import simulate
    with pytest.raises(ScenarioError, match="fmpy"):
        simulate(s, progress=False)
    assert any(r.name == "model.link1.com_x" for r in cli.settable("study1-rns"))


# --------------------------------------------------------------------------- measurement noise (the sensor FMU)

def test_noise_generator_statistics():
    """The counter-based generator: mean 0, standard deviation 1, no correlation between samples, channels or
    seeds; the same (t, seed) the same number; zero standard deviations pass the inputs through exactly."""
    from rnsfmu.fmu.sensor_model import noise_function
    f = noise_function(3)
    t = np.arange(0.0, 6.0, 1e-3)
    F = f.map(len(t))
    qd_in, f_in = np.linspace(-1, 1, 3 * len(t)).reshape(3, -1), np.linspace(0, 10, len(t)).reshape(1, -1)

    def noise(seed, sq=1.0, sf=1.0):
        qd, fm = F(qd_in, f_in, sq, sf, seed, t.reshape(1, -1))
        return np.vstack([np.array(qd) - qd_in, np.array(fm) - f_in])
    z = noise(7.0)
    assert np.all(np.abs(z.mean(axis=1)) < 4 / np.sqrt(len(t)))            # 4 standard errors
    assert np.all(np.abs(z.std(axis=1) - 1) < 0.05)
    assert all(abs(np.corrcoef(r[:-1], r[1:])[0, 1]) < 0.05 for r in z)
    assert np.all(np.abs(np.corrcoef(z)[np.triu_indices(4, 1)]) < 0.05)
    assert abs(np.corrcoef(z[0], noise(8.0)[0])[0, 1]) < 0.05
    assert np.array_equal(z, noise(7.0))
    assert np.mean(np.abs(z) > 3) < 0.006                                   # Gaussian tails, not uniform
    z2 = noise(7.0, 0.5, 2.0)
    assert np.allclose(z2[:3], 0.5 * z[:3], atol=1e-12) and np.allclose(z2[3], 2.0 * z[3], atol=1e-12)
    assert np.array_equal(noise(7.0, 0.0, 0.0), np.zeros_like(z))


def test_noise_sweep_through_the_sensor_fmu(tmp_path):
    """noise.* names put the sensor FMU between plant and controller: zero noise = the system without it, run
    for run; noise of std 0.2 N on f_meas is there in the signals (the sensor's output minus the plant's force);
    the noise is seeded (each run its own seed, recorded)."""
    from rnsfmu.families.planar import sensor as sensor_system
    from rnsfmu.ssp import simulate, sspxml
    out = tmp_path / "noise"
    sweep(["study1-os"], ["noise.f_std=[0,0.2]"], out, samples=1, kind="grid", workers=2, progress=False)
    rows = {r["noise.f_std"]: r for r in read_rows(out)}
    assert set(rows) == {0.0, 0.2} and {r["status"] for r in rows.values()} == {"ok"}
    assert rows[0.0]["noise.seed"] != rows[0.2]["noise.seed"]
    alone = _metrics("study1-os", {})
    for k, v in alone.items():
        assert rows[0.0][k] == pytest.approx(v, rel=1e-12, abs=1e-15), k
    assert rows[0.2]["max_force_error_after_1s"] > 10 * alone["max_force_error_after_1s"]
    s = load_scenario("study1-os")
    fmu_dir = engines.build_dir() / "fmus"
    sensor_system.build_sensor_fmu(fmu_dir)
    ssp = sensor_system.build_noisy_ssp(s, fmu_dir, tmp_path / "ssp")
    pset = sspxml.ssv_bytes(sspxml.ParameterSet("n", [sspxml.Parameter("noise.f_std", "Real", 0.2, "N"),
                                                      sspxml.Parameter("noise.seed", "Real", 3.0, "1")]))
    raw = simulate(ssp, parameter_sets={"sensor": pset})
    col = {c: i for i, c in enumerate(raw.columns)}
    d = raw.data[:, col["sensor.f_meas"]] - raw.data[:, col["plant.f_normal"]]
    assert abs(d.std() - 0.2) < 0.01 and abs(d.mean()) < 0.01
    qd = raw.data[:, col["sensor.theta_dot[1]"]] - raw.data[:, col["plant.theta_dot[1]"]]
    assert np.array_equal(qd, np.zeros_like(qd))                            # noise.theta_dot_std = 0
    again = simulate(ssp, parameter_sets={"sensor": pset})
    assert np.array_equal(again.data, raw.data)


def test_scaling_reports_wall_and_cpu_throughput():
    """``sweep.scaling``: per worker count the wall and the CPU-based throughput, the CPU share and the load; the
    CPU seconds are the runs' own (each run spends CPU, never more than its wall time times its one thread, plus
    the scheduler's slack), the speedups are relative to the first entry, and the CPU-based throughput is k over
    the mean CPU seconds of a run."""
    from rnsfmu.sweep import scaling
    out = scaling("study1-rns", ["surface.stiffness=log:2e4..1e5"], samples=2, workers=(1, 2))
    rows = out["rows"]
    assert [r["workers"] for r in rows] == [1, 2] and all(r["runs"] == 2 for r in rows)
    assert rows[0]["speedup"] == 1.0 and rows[0]["cpu_speedup"] == 1.0
    for r in rows:
        assert r["mean_run_cpu_seconds"] > 0 and r["wall_seconds"] > 0
        assert r["cpu_runs_per_second"] == pytest.approx(r["workers"] / r["mean_run_cpu_seconds"], rel=1e-12)
        assert 0 < r["cpu_share"] <= 1.2            # the runs cannot get more than k cores' time
        assert r["load"] >= 0
