"""The spatial study's report (rnsfmu/families/spatial/report.py) and `rnsfmu report --spatial/--sampling/--m0-sweep`.

Short reference runs only (the circle shortened to 1 s, the run stopped 0.3 s after it): ~30 s in all.
"""
import dataclasses
import math

import numpy as np
import pytest

SHORT = {"stop_time": 2.3, "seg1.duration": 1.0}      # one (fast) closed circle and the check 0.25 s after it


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    from rnsfmu.cli import execute
    from rnsfmu.report import WIDTH, Run
    from rnsfmu.families.spatial.report import spatial_scenario
    out = tmp_path_factory.mktemp("spatial_report")
    runs = {}
    for name in ("panda-rns21", "panda-os-posture"):
        sc = spatial_scenario(name, SHORT)
        table, metrics, error, seconds = execute(sc, "reference", out, progress=False)
        assert not error
        runs[name] = Run(sc, table, metrics, error, seconds)
    return runs


def test_format_spatial_table(runs):
    from rnsfmu.report import WIDTH, Run
    from rnsfmu.families.spatial.report import circle_drifts, format_spatial_table
    all_runs = dict(runs)
    all_runs["panda-rns-broken"] = Run(runs["panda-rns21"].scenario, None, {}, "unstable run at t = 1 s", math.nan)
    text = format_spatial_table(all_runs, "reference")
    lines = text.splitlines()
    assert max(len(ln) for ln in lines if not ln.startswith("  panda-rns-broken:")) <= WIDTH
    for head in ("max|dp|", "max|dR|", "|df|>1s", "peak|qd|", "tau/lim", "qd/lim", "range+", "cond(Jv)", "finite",
                 "|qd|1", "drift1", "end", "circ1", "KE1", "maxKE"):
        assert head in text, head
    assert "FAILED" in text and "failed runs:" in text
    # the figures printed are the run's
    m = runs["panda-rns21"].metrics
    assert f"{m['drift_1']:.4f}" in text and f"{m['max_tau_ratio']:.3f}" in text
    d = circle_drifts(runs["panda-rns21"])
    assert len(d) == 1 and 0 < d[0] < 1
    th = runs["panda-rns21"].table.group("theta")
    t = runs["panda-rns21"].table["t"]
    assert d[0] == pytest.approx(np.linalg.norm(th[np.argmin(abs(t - 2.0))] - th[np.argmin(abs(t - 1.0))]))
    assert f"{d[0]:.4f}" in text


def test_plot_spatial_one_set_per_sampling_period(runs, tmp_path):
    from rnsfmu.report import WIDTH, Run
    from rnsfmu.families.spatial.report import plot_spatial
    r = runs["panda-rns21"]
    fine = dataclasses.replace(r.scenario, name="panda-rns21-0.1ms", sampling_period=1e-4)
    all_runs = dict(runs, **{"panda-rns21-0.1ms": Run(fine, r.table, r.metrics, "", 1.0)})
    paths = plot_spatial(all_runs, tmp_path)
    names = {p.name for p in paths}
    for what in ("path", "force", "qd", "drift", "limits"):
        assert f"spatial_{what}.png" in names and f"spatial_{what}-0.1ms.png" in names
    assert all(p.stat().st_size > 10_000 for p in paths)
    assert plot_spatial({"x": Run(r.scenario, None, {}, "failed")}, tmp_path / "none") == []


def test_m0_sweep_changes_the_model_only(tmp_path):
    from rnsfmu.families.spatial.report import format_m0_table, m0_scenarios, m0_sweep, plot_m0
    scs = m0_scenarios([10.0, 1e4], [1e-3, 1e-4], overrides=SHORT)
    assert list(scs) == ["panda-rns21-m0=10", "panda-rns21-m0=10000", "panda-rns21-m0=10-0.1ms",
                         "panda-rns21-m0=10000-0.1ms"]
    a, b = scs["panda-rns21-m0=10"], scs["panda-rns21-m0=10000"]
    assert np.array_equal(a.q, b.q)                              # the plant unchanged
    i = list(a.plant_names).index("base.mass")
    assert a.p[i] == 10.0 and b.p[i] == 1e4 and a.sampling_period == 1e-3
    assert scs["panda-rns21-m0=10-0.1ms"].sampling_period == 1e-4 and scs["panda-rns21-m0=10-0.1ms"].substep == 1e-4
    runs = m0_sweep([10.0, 1e4], engine="reference", out_dir=tmp_path, overrides=SHORT)
    assert set(runs) == {"panda-rns21-m0=10", "panda-rns21-m0=10000"} and not any(r.error for r in runs.values())
    assert (tmp_path / "panda-rns21-m0=10.csv").is_file()
    text = format_m0_table(runs, "reference")
    assert "circ1" in text and max(map(len, text.splitlines())) <= 100
    assert [p.name for p in plot_m0(runs, tmp_path)] == ["m0_sweep.png"]


def test_report_flags_parse():
    import argparse
    from rnsfmu.cli import build_parser
    p = build_parser()
    a = p.parse_args(["report", "--spatial", "--sampling", "1e-3,1e-4", "--m0-sweep"])
    assert a.spatial and a.sampling == [1e-3, 1e-4] and a.m0_sweep == [10.0, 100.0, 1e3, 1e4]
    assert a.m0_scenario == "panda-rns21"
    a = p.parse_args(["report", "--m0-sweep", "10,1e4", "--m0-scenario", "panda-rns"])
    assert a.m0_sweep == [10.0, 1e4] and a.m0_scenario == "panda-rns" and not a.spatial and a.sampling is None
    a = p.parse_args(["report"])
    assert not a.spatial and a.sampling is None and a.m0_sweep is None and a.scenarios is None
    for bad in (["--sampling", "1e-3,x"], ["--sampling", "-1e-3"], ["--m0-sweep", "0"]):
        with pytest.raises(SystemExit):
            p.parse_args(["report"] + bad)
    assert isinstance(p, argparse.ArgumentParser)


def test_report_spatial_scenarios_through_the_cli(tmp_path, capsys):
    from rnsfmu.cli import main
    out = tmp_path / "r"
    rc = main(["report", "--scenarios", "panda-rns21", "--engine", "reference", "--set", "stop_time=0.05",
               "--sampling", "1e-3,5e-4", "--no-plots", "--no-progress", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    assert "spatial study, engine: reference" in text and "panda-rns21-0.5ms" in text
    assert "resid|qd|" not in text                               # no planar table
    assert (out / "panda-rns21.csv").is_file() and (out / "panda-rns21-0.5ms.json").is_file()
    assert main(["report", "--scenarios", "no-such-scenario", "--out", str(out)]) == 2


def test_ideal_circle_drift_follows_m0():
    """Ideal resolution: in range(M_Al^T) it tends to the pseudoinverse's as m0 grows; both differ from J_M#."""
    from rnsfmu.families.spatial.report import ideal_circle_drift, spatial_scenario
    s = spatial_scenario("panda-rns21", SHORT)
    d_j = ideal_circle_drift(s, "J", h=1e-2)
    d_mal = ideal_circle_drift(s, "M_Al", h=1e-2)
    d_10 = ideal_circle_drift(spatial_scenario("panda-rns21", dict(SHORT, **{"model.base.mass": 10.0})), "M_Al", h=1e-2)
    assert d_mal == pytest.approx(d_j, rel=1e-2)
    assert abs(d_10 - d_j) > 10 * abs(d_mal - d_j)
    with pytest.raises(ValueError):
        ideal_circle_drift(spatial_scenario("panda-rns21", {"stop_time": 2.0}))
