"""The realism study's machinery (rnsfmu/families/spatial/realism.py): its draws, its runs, its figures on crafted tables, its table
and the CLI's refusals. The study itself runs by ``rnsfmu report --realism`` (docs/realism.md)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rnsfmu import cli
from rnsfmu.families.spatial import realism
from rnsfmu.metrics import Table
from rnsfmu.scenarios import load_scenario
from rnsfmu.families.spatial.study import record_columns


def test_draws_are_reproducible_and_within_ten_percent():
    a, b = realism.inertial_draws(3, seed=5), realism.inertial_draws(3, seed=5)
    assert a == b and a != realism.inertial_draws(3, seed=6)
    s = load_scenario("panda-rns")
    true = dict(zip([f"model.{p}" for p in realism_names()], s.q[:s.arm_np]))
    assert len(a[0]) == 7 * 10                    # per link: mass, com x/y/z, six inertia entries (one factor)
    for d in a:
        for k, v in d.items():
            assert abs(v - true[k]) <= 0.1 * abs(true[k]) + 1e-15
        for link in range(1, 8):                  # one factor on the whole inertia tensor
            f = [d[f"model.link{link}.{e}"] / true[f"model.link{link}.{e}"] for e in ("ixx", "iyy", "izz")]
            assert max(f) - min(f) < 1e-12


def realism_names():
    from rnsfmu.families.spatial.scenarios import table_plant
    return [p.name for p in table_plant("panda").arm.layout.parameters]


def test_run_specs_cover_laws_conditions_and_draws():
    specs = realism.run_specs(draws=2)
    assert len(specs) == len(realism.LAWS) * (3 + 3 * 2)
    by = {(sp.scenario, sp.condition, sp.draw): sp.overrides for sp in specs}
    assert by[("panda-rns-deploy", "exact", 0)] == {"joint_stop.on": 1.0}
    both = by[("panda-os", "inertial+friction+payload", 2)]
    assert both["joint_friction.on"] == 1.0 and both["payload.mass"] == 0.5 and "model.link3.mass" in both
    ref_all = by[("panda-os", "all", 1)]
    assert ref_all["fci_gravity"] == 1.0 and ref_all["delay"] is True
    fmu_all = {(sp.scenario, sp.condition, sp.draw): sp.overrides for sp in realism.run_specs(2, engine="fmpy")}
    assert fmu_all[("panda-os", "all", 2)]["sensor.delay.samples"] == 1
    assert fmu_all[("panda-os", "all", 2)]["sensor.noise.seed"] == 2.0
    for sp in specs[:9]:                          # every override is a name the scenario accepts
        ov = dict(sp.overrides)
        ov.pop("delay", None)
        load_scenario(sp.scenario, **ov)


def _crafted(s, theta, tau=None):
    """A table of the spatial columns with the given joint angles (rows), everything else quiet."""
    cols = record_columns(7)
    n = len(theta)
    data = np.zeros((n, len(cols)))
    data[:, 0] = np.linspace(0.0, s.stop_time, n)
    for k in range(7):
        data[:, cols.index(f"theta[{k + 1}]")] = theta[:, k]
        if tau is not None:
            data[:, cols.index(f"tau_cmd[{k + 1}]")] = tau[:, k]
    data[:, cols.index("f_des")] = 10.0
    data[:, cols.index("f_normal")] = 10.0
    data[:, cols.index("position_error")] = 1e-3
    return Table(cols, data)


def test_figures_of_a_crafted_run():
    s = load_scenario("panda-rns", stop_time=15.0)
    from rnsfmu.families.spatial.scenarios import table_plant
    desc = table_plant("panda").desc
    n = 1501
    theta = np.tile(np.asarray(s.theta0), (n, 1))
    theta[700:710, 3] = desc.joints[3].upper + 0.02           # joint 4 0.02 rad past its upper limit for a while
    theta[1000:, 0] = s.theta0[0] - 0.3                      # joint 1 moved by 0.3 rad later
    tau = np.zeros((n, 7))
    tau[5, 6] = 0.5 * desc.joints[6].effort
    fig = realism.run_figures(_crafted(s, theta, tau), s)
    assert fig["limit_margin"] == pytest.approx(-0.02)
    assert fig["limit_contacts"] == 1.0
    assert fig["tau_ratio"] == pytest.approx(0.5)
    assert fig["position_error"] == pytest.approx(1e-3) and fig["force_error"] == 0.0
    assert fig["drift_3"] == pytest.approx(0.3)                  # after the third circle (14.25 s): joint 1 moved
    assert not realism.done(fig)                                 # out of range and drifted
    # the FCI mode: the motor torque is the command plus the true arm's gravity
    s_fci = load_scenario("panda-rns", fci_gravity=1.0)
    fig_fci = realism.run_figures(_crafted(s_fci, np.tile(np.asarray(s.theta0), (n, 1))), s_fci)
    g = np.array(table_plant("panda").arm.functions()["g"](s.theta0, s.q[:s.arm_np])).ravel()
    assert fig_fci["tau_ratio"] == pytest.approx(np.max(np.abs(g) / [j.effort for j in desc.joints]))
    assert fig_fci["limit_margin"] > 0 and fig_fci["limit_contacts"] == 0
    assert realism.done(fig_fci)                                 # 1 mm is within "<= 1 mm"
    assert not realism.done({**fig_fci, "position_error": 1.01e-3})
    assert not realism.done({**fig_fci, "force_error": 0.11}) and not realism.done({**fig_fci, "drift_3": 0.11})


def test_table_counts_and_percentiles():
    rows = []
    for i in range(1, 11):
        rows.append({"law": "RNS-C deploy", "scenario": "panda-rns-deploy", "condition": "inertial", "draw": i,
                     "status": "ok", "done": float(i <= 9), "position_error": i * 1e-4, "orientation_error": 1e-4,
                     "force_error": 0.01, "drift_1": 0.01, "drift_2": 0.02, "drift_3": 0.03,
                     "limit_margin": 0.1 - (0.2 if i == 10 else 0.0), "limit_contacts": float(i == 10),
                     "tau_ratio": 0.3, "qd_ratio": 0.4, "finite": 1.0})
    rows.append({**rows[0], "draw": 11, "status": "unstable at 3.000 s: |tau| = 1e8"})
    d = realism.summary(rows)["RNS-C deploy"]["inertial"]
    assert d["runs"] == 11 and d["failed"] == 1 and d["out_of_range"] == 2 and d["done"] == 9
    assert d["position_error"] == pytest.approx((5.5e-4, np.percentile(np.arange(1, 11) * 1e-4, 90)))
    assert d["limit_margin"][1] == pytest.approx(np.percentile([0.1] * 9 + [-0.1], 10))
    text = realism.format_table(rows)
    assert "| RNS-C deploy | inertial | 11 (1 failed) |" in text and "| 2/11 | 9/11 |" in text


def test_a_run_that_fails_is_a_row():
    spec = realism.RunSpec("x", "panda-rns", "exact", 0, {"nosuch": 1.0})
    row = realism.run_one(spec)
    assert row["status"].startswith("error: ScenarioError") and row["done"] == 0.0 and math.isfinite(row["seconds"])


@pytest.mark.parametrize("argv, text", [
    (["--realism", "--engine", "libcosim"], "--engine reference or fmpy"),
    (["--realism", "--engine", "reference", "--realism-draws", "0"], ">= 1"),
    (["--realism", "--engine", "reference", "--realism-laws", "panda-nosuch"], "unknown panda-nosuch"),
    (["--realism", "--engine", "reference", "--realism-conditions", "moon"], "unknown moon"),
    (["--realism", "--engine", "reference", "--spatial"], "takes no"),
])
def test_cli_refuses_bad_realism_options(argv, text, capsys, tmp_path):
    assert cli.main(["report", *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert text in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "realism").exists()


def test_cli_runs_a_small_study(monkeypatch, tmp_path, capsys):
    """The CLI path end to end with the runs replaced by a stub (the real runs: docs/realism.md's command)."""
    seen = []

    def fake(spec, engine="reference"):
        seen.append((spec.scenario, spec.condition, spec.draw, engine))
        return {"law": spec.law, "scenario": spec.scenario, "condition": spec.condition, "draw": spec.draw,
                "status": "ok", "noise": 0.0, "seconds": 0.0, "done": 1.0, "finite": 1.0,
                **{f: 0.0 for f in realism.FIGURES}, "limit_margin": 0.5}
    monkeypatch.setattr(realism, "_runner", lambda args: fake(*args))
    argv = ["report", "--realism", "--engine", "reference", "--realism-draws", "2", "--realism-laws",
            "panda-os-deploy,panda-rns-deploy", "--realism-conditions", "exact,inertial", "--out", str(tmp_path)]
    assert cli.main(argv) == 0
    assert len(seen) == 2 * (1 + 2)
    out = capsys.readouterr().out
    assert "| RNS-C deploy | inertial | 2 |" in out and (tmp_path / "realism" / "realism_table.md").is_file()
    seen.clear()
    assert cli.main(argv) == 0 and seen == []               # resumed: every run kept


@pytest.mark.slow
def test_two_dask_workers_give_the_rows_of_one_process(tmp_path):
    """--realism-workers 2 runs on a Dask LocalCluster (sweep.dask_client) and gives the rows of the in-process run,
    in the same order (builds the Panda's deploy FMUs: slow)."""
    kw = dict(draws=1, seed=19, engine="fmpy", laws=[("OS-C deploy", "panda-os-deploy")], conditions=["exact", "inertial"],
              say=lambda text: None)
    one = realism.run_study(tmp_path / "one", workers=1, **kw)
    two = realism.run_study(tmp_path / "two", workers=2, **kw)
    assert (tmp_path / "two" / "realism_workers.log").is_file()
    strip = lambda rows: [{k: v for k, v in r.items() if k != "seconds"} for r in rows]   # noqa: E731
    assert len(one) == 2 and strip(one) == strip(two)
