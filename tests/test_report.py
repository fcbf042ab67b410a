"""The planar report a reader compares (issue 12 item 6): tables of at most 100 columns, the error panels and the
EE path with arm snapshots."""
import math

import numpy as np
import pytest

from rnsfmu.families.planar.study import compute_metrics
from rnsfmu.families.planar.study import simulate
from rnsfmu.report import WIDTH, Run
from rnsfmu.families.planar.report import format_table, plot_path, plot_study1
from rnsfmu.scenarios import load_scenario


@pytest.fixture(scope="module")
def short_runs():
    runs = {}
    for name in ("study1-os", "study1-rns", "study2-rns"):
        s = load_scenario(name, stop_time=0.3)
        t = simulate(s, progress=False)
        runs[name] = Run(s, t, compute_metrics(t, kind=s.controller, half_cycle_time=s.half_cycle_time), "", 0.4)
    return runs


def test_table_fits_100_columns_and_keeps_every_figure(short_runs):
    failed = Run(load_scenario("study1-rns21"), None, {}, "fmi2DoStep failed at t = 0.1 s", math.nan)
    text = format_table({**short_runs, "study1-rns21": failed})
    lines = text.splitlines()
    assert max(len(line) for line in lines) <= WIDTH
    for head in ("peak|qd|", "resid|qd|", "cond(JM-1JT)", "max|tau|", "|df|>1s", "ns decay", "max|dp|"):
        assert any(head in line for line in lines), head
    import re
    assert re.search(r"study1-rns21 +FAILED", text) and "fmi2DoStep failed" in text
    # a group's table leaves out the runs that have none of its figures (study 1 rows in the null-space table)
    ns = text[text.index("null space (study 2)"):text.index("paper: Sec. 5.3.1")]
    assert "study2-rns" in ns and "study1-os " not in ns
    peak = f"{short_runs['study1-rns'].metrics['peak_qd_norm']:.4g}"
    assert peak in text


def test_fig4_has_error_panels_and_the_path_figure(short_runs, tmp_path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    created = []
    real = plt.subplots

    def spy(*a, **k):
        fig, ax = real(*a, **k)
        created.append(fig)
        return fig, ax
    plt.subplots = spy
    try:
        paths = plot_study1(short_runs, ["study1-os", "study1-rns"], tmp_path)
    finally:
        plt.subplots = real
    names = [p.name for p in paths]
    assert names[:2] == ["fig4_study1_ee.png", "fig4_study1_path.png"]
    fig4 = created[0]
    labels = [a.get_ylabel() for a in fig4.axes]
    assert "|f_des - f| [N]" in labels and any("x_des - x" in lab for lab in labels)
    assert all(fig4.axes[i].get_yscale() == "log" for i in (3, 4))
    path_fig = created[1]
    assert len(path_fig.axes) == 2
    # the arm snapshots are drawn from the plant's kinematics: the last point of each is on the EE path
    ax = path_fig.axes[1]
    t = short_runs["study1-rns"].table
    ee_end = np.array([t["ee_x"][-1], t["ee_z"][-1]])
    snaps = [ln for ln in ax.get_lines() if ln.get_marker() == "o"]
    assert len(snaps) == 7
    last = np.array([snaps[-1].get_xdata()[-1], snaps[-1].get_ydata()[-1]])
    np.testing.assert_allclose(last, ee_end, atol=1e-9)
    for p in paths:
        assert p.stat().st_size > 5000


def test_plot_path_alone(short_runs, tmp_path):
    p = plot_path(short_runs, ["study2-rns"], tmp_path / "p.png", "title")
    assert p.stat().st_size > 5000
