"""The user's examples (issue 12 item 1; docs/using-the-fmus.md) run, and give what the project's own runs give."""
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rnsfmu import cli
from rnsfmu.engines import pack
from rnsfmu.scenarios import load_scenario
from rnsfmu.ssp import diagram, runner

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _csv(path, rows=None):
    return np.genfromtxt(path, delimiter=",", names=True, max_rows=rows, deletechars="")


@pytest.fixture(scope="module")
def study(fmus, tmp_path_factory):
    """study1-rns: its .ssp and the fmpy and libcosim runs of the project (0.3 s)."""
    out = tmp_path_factory.mktemp("examples")
    s = load_scenario("study1-rns")
    ssp = pack(s, Path(fmus["rnsfmu_plant"]).parent, out / "ssp")
    runs = {}
    for engine in ("fmpy", "libcosim"):
        assert cli.main(["run", str(ssp), "--engine", engine, "--out", str(out / engine), "--no-progress"]) == 0
        runs[engine] = out / engine / "study1-rns.csv"
    return ssp, runs, out


def test_fmpy_master_on_the_plant_equals_the_runner(fmus, study, tmp_path):
    ssp, runs, _ = study
    r = subprocess.run([sys.executable, str(EXAMPLES / "fmpy_master.py"), str(fmus["rnsfmu_rns_controller"]),
                        str(fmus["rnsfmu_plant"]), str(fmus["rnsfmu_trajectory"]), "0.3"],
                       capture_output=True, text=True, check=True, timeout=300)
    (tmp_path / "ex.csv").write_text(r.stdout)
    ex, ref = _csv(tmp_path / "ex.csv"), _csv(runs["fmpy"], 301)
    assert len(ex) == 301
    for col in ("tau[1]", "tau[2]", "tau[3]", "f_normal"):
        np.testing.assert_allclose(ex[col], ref[col], rtol=0, atol=1e-12)
    assert np.max(np.abs(ex["f_normal"])) > 0.1          # the run did press on the surface


def test_libcosim_example_equals_the_libcosim_engine(study, tmp_path):
    pytest.importorskip("libcosimpy")
    ssp, runs, _ = study
    out = tmp_path / "lc.csv"
    subprocess.run([sys.executable, str(EXAMPLES / "libcosim_ssp.py"), str(ssp), str(out), "0.3"],
                   capture_output=True, text=True, check=True, timeout=300)
    ex, ref = _csv(out), _csv(runs["libcosim"], 302)
    assert len(ex) == 300 and ex["t"][0] == pytest.approx(1e-3)
    for col in ("theta[1]", "f_normal", "tau[1]", "tau[3]"):
        np.testing.assert_allclose(ex[col], ref[col][1:301], rtol=0, atol=1e-12)


@pytest.mark.skipif(shutil.which("cc") is None, reason="needs cc")
def test_c_program_drives_the_exported_law(study, tmp_path):
    _, runs, _ = study
    law = tmp_path / "law"
    assert cli.main(["export-c", "rns", str(law)]) == 0
    exe = tmp_path / "replay"
    subprocess.run(["cc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-I", str(law),
                    str(EXAMPLES / "c_law" / "replay.c"), "-c", "-o", str(tmp_path / "replay.o")], check=True)
    subprocess.run(["cc", "-O2", "-I", str(law), str(tmp_path / "replay.o"), str(law / "rns_controller.c"),
                    str(law / "rns_controller_casadi.c"), "-lm", "-o", str(exe)], check=True, capture_output=True)
    r = subprocess.run([str(exe), str(runs["fmpy"])], capture_output=True, text=True, check=True)
    m = re.match(r"rows (\d+), max \|tau - tau_fmu\| = (\S+) N.m", r.stdout)
    assert m, r.stdout
    assert int(m.group(1)) == 6001 and float(m.group(2)) < 1e-9
    # and it notices when the law differs: the OS-C run's torques are not RNS-C's
    assert cli.main(["run", "study1-os", "--engine", "reference", "--out", str(tmp_path / "os"),
                     "--set", "stop_time=0.5", "--no-progress"]) == 0
    r = subprocess.run([str(exe), str(tmp_path / "os" / "study1-os.csv")], capture_output=True, text=True)
    assert r.returncode == 0 and float(r.stdout.split("= ")[1].split()[0]) > 1e-3


def test_docs_diagram_is_what_the_command_draws(study, tmp_path, capsys):
    ssp, _, _ = study
    info = runner.load(ssp, tmp_path)
    text = (ROOT / "docs" / "using-the-fmus.md").read_text()
    assert diagram.mermaid(info) in text
    assert diagram.mermaid(info) in (ROOT / "README.md").read_text()
    assert cli.main(["diagram", str(ssp), "--mermaid", "--out", str(tmp_path / "d.png")]) == 0
    assert diagram.mermaid(info) in capsys.readouterr().out
    assert (tmp_path / "d.png").stat().st_size > 5000


def test_collapse_names():
    assert diagram.collapse(["theta[1]", "theta[2]", "theta[3]", "f", "b_x", "b_y", "b_z", "q[2]", "q[4]"]) == \
        ["theta[1..3]", "f", "b_{x,y,z}", "q[2]", "q[4]"]
