"""What a new user reads and sees (issue 23 item 6): short messages for mistyped names, clean defaults in
``rnsfmu params``, Mermaid alone from ``diagram --mermaid``, and the figures' scales, units and titles (checked
on the matplotlib objects, not on pixels)."""
import math

import numpy as np
import pytest

from rnsfmu import cli, report
from rnsfmu.families.planar import report as planar_report
from rnsfmu.families.planar.study import compute_metrics
from rnsfmu.plant import DescriptionError, from_urdf
from rnsfmu.plant.arms import FR3_URDF
from rnsfmu.families.planar.study import simulate
from rnsfmu.report import Run
from rnsfmu.scenarios import load_scenario


def run_cli(capsys, *args):
    capsys.readouterr()
    rc = cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


def one_line(text):
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert len(lines) == 1, text
    return lines[0]


# --------------------------------------------------------------------------- messages

@pytest.mark.parametrize("command", ["params", "analyze"])
def test_a_mistyped_set_name_names_the_closest_and_where_to_look(capsys, command):
    rc, out, err = run_cli(capsys, command, "study1-rns", "--set", "kpp=50")
    assert rc == 2
    line = one_line(err)
    assert "unknown parameter 'kpp'; did you mean kp" in line
    assert "`rnsfmu params study1-rns` lists every name" in line
    assert len(line) < 200 and "surface.stiffness" not in line      # not the list of every name


def test_a_mistyped_name_with_nothing_close_still_points_to_params(capsys):
    rc, out, err = run_cli(capsys, "params", "panda-rns", "--set", "zzzzzz=1")
    assert rc == 2 and one_line(err) == ("rnsfmu: error: unknown parameter 'zzzzzz' (`rnsfmu params panda-rns` "
                                         "lists every name)")
    rc, out, err = run_cli(capsys, "params", "panda-rns", "--set", "orient.pich=0")
    assert "did you mean orient.pitch" in one_line(err)


def test_a_mistyped_scenario_names_the_closest(capsys):
    rc, out, err = run_cli(capsys, "params", "study1-rnss")
    assert rc == 2
    line = one_line(err)
    assert "unknown scenario 'study1-rnss'; did you mean study1-rns" in line and "`rnsfmu list`" in line
    assert "panda-os" not in line and len(line) < 200


def test_params_defaults_have_no_float_noise():
    assert cli._text(1.1102230246251565e-16) == "0" and cli._text(-2e-17) == "0"
    assert cli._text(0.1 + 0.2) == "0.3" and cli._text(4.970684) == "4.970684"
    assert float(cli._text(math.pi)) == pytest.approx(math.pi, rel=1e-12)
    assert cli._text(1e-9) == "1e-09" and cli._text(2.5e6) == "2.5e+06"       # small and large values stay
    rows = {r.name: r for r in cli.settable("panda-rns")}
    assert rows["orient.pitch"].default == "0"
    assert not [r.name for r in rows.values() if "e-1" in r.default and float(r.default.split(",")[0]) != 0
                and abs(float(r.default.split(",")[0])) < 1e-12]


def test_params_columns_hold_with_long_defaults(capsys, monkeypatch):
    real = cli.settable

    def with_a_long_one(*a, **k):
        rows = real(*a, **k)
        rows[1] = cli.Settable(rows[1].group, rows[1].name, ",".join(["0.785398163397"] * 7), rows[1].unit,
                               "a long default")
        return rows
    monkeypatch.setattr(cli, "settable", with_a_long_one)
    rc, out, err = run_cli(capsys, "params", "panda-rns")
    assert rc == 0
    rows = with_a_long_one("panda-rns")
    lines = out.splitlines()
    heads = [ln for ln in lines if ln.lstrip().startswith("NAME") and "DESCRIPTION" in ln]
    col = heads[0].index("DESCRIPTION")
    assert all(h.index("DESCRIPTION") == col for h in heads)
    for r in rows:
        hits = [ln for ln in lines if ln.endswith("  " + r.description)]
        assert hits, r.name
        assert any(len(ln) - len(r.description) == col for ln in hits), (r.name, hits)
    long = next(i for i, ln in enumerate(lines) if "0.785398163397,0.785398163397" in ln)
    assert lines[long + 1].endswith("a long default")


def test_diagram_mermaid_prints_only_mermaid(fmus, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, out, err = run_cli(capsys, "diagram", "study1-rns", "--mermaid")
    assert rc == 0 and out.startswith("```mermaid\nflowchart") and out.rstrip().endswith("```")
    assert "wrote" not in out + err
    assert not (tmp_path / "results").exists() and not list(tmp_path.rglob("*.png"))
    rc, out, err = run_cli(capsys, "diagram", "study1-rns", "--mermaid", "--out", tmp_path / "d.png")
    assert rc == 0 and out.startswith("```mermaid\nflowchart") and (tmp_path / "d.png").is_file()


def test_a_missing_urdf_link_names_the_urdfs_links():
    with pytest.raises(DescriptionError) as err:
        from_urdf(FR3_URDF, "link0", "tool1")
    msg = str(err.value)
    assert "no link named 'tool1'" in msg and "its links: base, link0, " in msg and "link7" in msg
    assert "\n" not in msg and "in all" not in msg            # 22 links: all of them
    with pytest.raises(DescriptionError, match="no link named 'link77'; closest: link7"):
        from_urdf(FR3_URDF, "link0", "link77")


# --------------------------------------------------------------------------- figures

@pytest.fixture(scope="module")
def short_runs():
    """0.3 s reference runs of both studies; the 90 deg scenarios' Runs reuse study 1's tables (their titles are
    what is checked)."""
    runs = {}
    for name in ("study1-os", "study1-rns", "study2-os", "study2-rns"):
        s = load_scenario(name, stop_time=0.3)
        t = simulate(s, progress=False)
        runs[name] = Run(s, t, compute_metrics(t, kind=s.controller, half_cycle_time=s.half_cycle_time), "", 0.4)
    for name in ("study1-os", "study1-rns"):
        runs[f"{name}-90"] = Run(load_scenario(f"{name}-90"), runs[name].table, runs[name].metrics, "", 0.4)
    return runs


@pytest.fixture
def figures(monkeypatch):
    """{file name: the matplotlib Figure} of every figure the report saves (kept open for the test)."""
    saved = {}

    def keep(fig, path):
        fig.tight_layout()
        saved[path.name] = fig
        return path
    monkeypatch.setattr(planar_report, "save", keep)
    yield saved
    import matplotlib.pyplot as plt
    for fig in saved.values():
        plt.close(fig)


def test_fig5_panels_share_one_y_scale_per_row(short_runs, figures, tmp_path):
    planar_report.plot_study1(short_runs, ["study1-os", "study1-rns"], tmp_path)
    fig = figures["fig5_study1_joints.png"]
    axes = np.array(fig.axes).reshape(2, 2)
    for row in axes:
        assert row[0].get_ylim() == row[1].get_ylim()
        peaks = [np.nanmax(np.abs(np.concatenate([ln.get_ydata() for ln in a.get_lines()]))) for a in row]
        lo, hi = row[0].get_ylim()
        assert hi >= max(peaks) * 0.999 or -lo >= max(peaks) * 0.999      # both laws' peaks on the one scale
    # the velocity row: OS-C's peak and RNS-C's differ, yet are drawn on the same axis range
    assert axes[0, 0].get_title() == "OS-C" and axes[0, 1].get_title() == "RNS-C"


def test_fig4_and_fig6_log_panels_start_where_the_data_do(short_runs, figures, tmp_path):
    planar_report.plot_study1(short_runs, ["study1-os", "study1-rns"], tmp_path)
    panels = [a for a in figures["fig4_study1_ee.png"].axes + figures["fig6_study1_criteria.png"].axes
              if a.get_yscale() == "log"]
    assert len(panels) == 3             # the two error panels of Fig. 4, the kinetic energy of Fig. 6
    for a in panels:
        ys = []
        for ln in a.get_lines():
            x, y = np.asarray(ln.get_xdata(), float), np.asarray(ln.get_ydata(), float)
            assert x.size and x.min() > 0                  # no point at t = 0
            assert not np.any(y == 1e-12)                  # no invented floor
            ys.append(y[np.isfinite(y)])
        ys = np.concatenate(ys)
        floor = max(ys.min(), ys.max() * 10.0 ** -report.LOG_DECADES)   # set by the data
        assert floor / 10.0001 <= a.get_ylim()[0] <= floor         # the axis starts at the data's decade
        assert a.get_ylim()[0] > 1e-12 or ys.max() < 1e-4


def test_fig8_null_space_velocity_has_its_unit(short_runs, figures, tmp_path):
    planar_report.plot_study2(short_runs, ["study2-os", "study2-rns"], tmp_path)
    fig = figures["fig8_study2_joints.png"]
    lower = [a for a in fig.axes if a.get_yscale() == "log"]
    assert len(lower) == 2 and all(a.get_ylabel() == "null-space velocity [rad/s]" for a in lower)
    assert all(a.get_ylabel().endswith("[rad/s]") for a in fig.axes)


def test_the_path_plot_names_its_instants(short_runs, figures, tmp_path):
    planar_report.plot_study1(short_runs, ["study1-os", "study1-rns"], tmp_path)
    title = figures["fig4_study1_path.png"]._suptitle.get_text()
    t = short_runs["study1-os"].table["t"]
    idx = np.linspace(0, len(t) - 1, 7).astype(int)
    assert "arm drawn at t = " + ", ".join(f"{t[k]:.3g}" for k in idx) + " s" in title


def test_study1_90_says_it_is_the_90_deg_arc(short_runs, figures, tmp_path):
    planar_report.plot_study1(short_runs, ["study1-os-90", "study1-rns-90"], tmp_path, suffix="-90")
    planar_report.plot_study1(short_runs, ["study1-os", "study1-rns"], tmp_path)
    for name in ("fig4_study1-90_ee.png", "fig5_study1-90_joints.png", "fig6_study1-90_criteria.png",
                 "fig4_study1-90_path.png"):
        assert figures[name]._suptitle.get_text().startswith("Study 1-90 (90 deg arc)"), name
    assert figures["fig4_study1_ee.png"]._suptitle.get_text().startswith("Study 1 (45 deg arc)")
