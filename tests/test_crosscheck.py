"""`rnsfmu crosscheck`: reference results in the FMI cross-check layout (issue 14 item 6)."""
from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.util import read_csv

from rnsfmu import cli
from rnsfmu.engines import pack
from rnsfmu.scenarios import load_scenario
from rnsfmu.ssp import simulate

STOP = 0.3


@pytest.fixture(scope="module")
def tree(fmus, tmp_path_factory):
    out = tmp_path_factory.mktemp("crosscheck")
    assert cli.main(["crosscheck", "--out", str(out), "--set", f"stop_time={STOP}"]) == 0
    (root,) = list((out / "fmus" / "2.0" / "cs" / "linux64" / "rnsfmu").iterdir())
    s = load_scenario("study1-rns", stop_time=STOP)
    raw = simulate(pack(s, Path(fmus["rnsfmu_plant"]).parent, out / "ssp"))
    return root, {c: raw.data[:, j] for j, c in enumerate(raw.columns)}, raw.time


def test_layout_and_files(tree):
    root, _, _ = tree
    assert sorted(p.name for p in root.iterdir()) == ["rnsfmu_plant", "rnsfmu_rns_controller", "rnsfmu_trajectory"]
    for folder in root.iterdir():
        mid = folder.name
        names = {p.name for p in folder.iterdir()}
        want = {f"{mid}.fmu", f"{mid}_ref.csv", f"{mid}_ref.opt", "ReadMe.md"} | (
            set() if mid == "rnsfmu_trajectory" else {f"{mid}_in.csv"})
        assert names == want, (mid, names)
        opt = dict(line.split(", ") for line in (folder / f"{mid}_ref.opt").read_text().splitlines())
        assert float(opt["StartTime"]) == 0.0 and float(opt["StopTime"]) == pytest.approx(STOP)
        assert float(opt["StepSize"]) == 1e-3 and float(opt["RelTol"]) > 0
        ref = read_csv(str(folder / f"{mid}_ref.csv"))
        assert ref.dtype.names[0] == "time" and len(ref) == round(STOP / 1e-3) + 1
        assert (folder / f"{mid}_ref.csv").read_text().startswith('"time",')


def test_references_mean_what_the_readme_says(tree):
    root, sig, time = tree
    plant = read_csv(str(root / "rnsfmu_plant" / "rnsfmu_plant_ref.csv"))
    for n in ("theta[1]", "theta_dot[3]", "f_normal", "ee_x"):
        np.testing.assert_allclose(plant[n], sig[f"plant.{n}"], rtol=0, atol=1e-12)
    ctrl = read_csv(str(root / "rnsfmu_rns_controller" / "rnsfmu_rns_controller_ref.csv"))
    for k in (1, 2, 3):                 # row t + h: the law at the inputs of t (one row later than the system run)
        np.testing.assert_allclose(ctrl[f"tau[{k}]"][1:], sig[f"controller.tau[{k}]"][:-1], rtol=0, atol=1e-12)
        assert ctrl[f"tau[{k}]"][0] == pytest.approx(sig[f"controller.tau[{k}]"][0], abs=1e-12)
    assert "one row" not in (root / "rnsfmu_plant" / "ReadMe.md").read_text()
    assert "row t + h of the reference holds the law" in (root / "rnsfmu_rns_controller" / "ReadMe.md").read_text()
    traj = read_csv(str(root / "rnsfmu_trajectory" / "rnsfmu_trajectory_ref.csv"))
    np.testing.assert_allclose(traj["f_des"], sig["trajectory.f_des"], rtol=0, atol=1e-12)
    assert np.max(traj["f_des"]) > 1.0


def test_an_importer_reproduces_the_reference_from_the_files(tree):
    """What a user does: the FMU of the folder, its _in.csv and _ref.opt, compared with _ref.csv."""
    root, _, _ = tree
    folder = root / "rnsfmu_plant"
    opt = dict(line.split(", ") for line in (folder / "rnsfmu_plant_ref.opt").read_text().splitlines())
    res = simulate_fmu(str(folder / "rnsfmu_plant.fmu"), stop_time=float(opt["StopTime"]),
                       step_size=float(opt["StepSize"]), output_interval=float(opt["StepSize"]),
                       input=read_csv(str(folder / "rnsfmu_plant_in.csv")))
    ref = read_csv(str(folder / "rnsfmu_plant_ref.csv"))
    np.testing.assert_allclose(res["theta[2]"], ref["theta[2]"], rtol=0, atol=1e-12)


def test_values_other_than_the_defaults_are_refused(fmus, tmp_path, capsys):
    """study1-rns21 runs RNS-C with k_rl = 1 (default 0): the layout has no parameter file, so it is refused."""
    assert cli.main(["crosscheck", "--scenario", "study1-rns21", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "k_rl = 1.0 (FMU default 0.0)" in err[0]
