"""Untrusted input (issue 15): crafted .ssp archives, abusive --set values, malformed files.

Every crafted archive runs through ``rnsfmu run FILE.ssp`` on both engines (fmpy, libcosim) inside a
sandbox folder that holds the working folder, the temporary folder (TMPDIR) and the output folder;
afterwards nothing may exist in the sandbox that was not there before, apart from the output folder,
the temporary folder must be empty, the exit code is 2 and stderr is one line without a traceback.
"""
from __future__ import annotations

import io
import os
import re
import signal
import stat
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.filterwarnings("ignore:Duplicate name:UserWarning")

from helpers import write_zip, zip_members
from rnsfmu import cli
from rnsfmu.scenarios import ScenarioError, load_scenario
from rnsfmu.families.planar.system import build_ssp
from rnsfmu.ssp import SSPError, SSPRunError, archive, runner

PLANT_FMU = "resources/rnsfmu_plant.fmu"


@pytest.fixture(scope="module")
def base(fmus, tmp_path_factory) -> Path:
    fmu_dir = Path(next(iter(fmus.values()))).parent
    return build_ssp(load_scenario("study1-os", stop_time=0.01), fmu_dir, tmp_path_factory.mktemp("base"))


_members, _write = zip_members, write_zip


def _edit_ssd(base: Path, dst: Path, fn) -> Path:
    return _write(dst, [(i, fn(d.decode()).encode() if i.filename == "SystemStructure.ssd" else d)
                        for i, d in _members(base)])


def _rename(text: str, old: str, new: str) -> str:
    return (text.replace(f'name="{old}"', f'name="{new}"').replace(f'Element="{old}"', f'Element="{new}"'))


def _extra_member(base: Path, dst: Path, name: str, data: bytes = b"x", symlink=False) -> Path:
    info = zipfile.ZipInfo(name)
    if symlink:
        info.create_system = 3
        info.external_attr = (stat.S_IFLNK | 0o777) << 16
    return _write(dst, _members(base) + [(info, data)])


def _in_fmu(base: Path, dst: Path, name: str) -> Path:
    out = []
    for info, data in _members(base):
        if info.filename == PLANT_FMU:
            buf = io.BytesIO()
            with zipfile.ZipFile(io.BytesIO(data)) as zin, zipfile.ZipFile(buf, "w") as zout:
                for i in zin.infolist():
                    zout.writestr(i, zin.read(i))
                zout.writestr(name, b"evil")
            data = buf.getvalue()
        out.append((info, data))
    return _write(dst, out)


def _big_member(base: Path, dst: Path) -> Path:
    with zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as z:
        for info, data in _members(base):
            z.writestr(info, data)
        with z.open("resources/big.bin", "w") as f:          # streamed: the test never holds it in memory
            block = bytes(2 ** 20)
            for _ in range(archive.MAX_MEMBER_BYTES // 2 ** 20 + 4):
                f.write(block)
    return dst


CRAFTED = {
    # component names used as file names
    "component-dotdot": lambda b, d: _edit_ssd(b, d, lambda s: _rename(s, "plant", "../../x")),
    "component-absolute": lambda b, d: _edit_ssd(b, d, lambda s: _rename(s, "plant", str(d.parent / "abs-x"))),
    "component-separator": lambda b, d: _edit_ssd(b, d, lambda s: _rename(s, "plant", "a/b")),
    "component-dot-fmu": lambda b, d: _edit_ssd(b, d, lambda s: _rename(s, "controller", "plant.fmu")),
    # archive members
    "member-dotdot": lambda b, d: _extra_member(b, d, "../../evil.txt"),
    "member-absolute": lambda b, d: _extra_member(b, d, str(d.parent / "abs-evil.txt")),
    "member-backslash": lambda b, d: _extra_member(b, d, "..\\..\\evil.txt"),
    "member-symlink": lambda b, d: _extra_member(b, d, "resources/link", b"/etc/passwd", symlink=True),
    "member-duplicate": lambda b, d: _extra_member(b, d, "resources/plant.ssv"),
    "member-case-collision": lambda b, d: _extra_member(b, d, "resources/Plant.ssv"),
    "member-file-and-folder": lambda b, d: _extra_member(b, d, "resources/plant.ssv/x"),
    "fmu-member-dotdot": lambda b, d: _in_fmu(b, d, "../../../evil.txt"),
    "fmu-member-absolute": lambda b, d: _in_fmu(b, d, "/tmp/rnsfmu-evil-in-fmu.txt"),
    "member-too-large": _big_member,
    # documents and timing
    "entity-in-algorithm": lambda b, d: _edit_ssd(b, d, lambda s: s.replace(
        "?>", '?>\n<!DOCTYPE x [<!ENTITY e "1e-3">]>', 1).replace('baseStepSize="0.001"', 'baseStepSize="&e;"')),
    "tiny-step": lambda b, d: _edit_ssd(b, d, lambda s: s.replace('baseStepSize="0.001"', 'baseStepSize="1e-09"')),
    "huge-stop": lambda b, d: _edit_ssd(b, d, lambda s: re.sub(r'stopTime="[^"]*"', 'stopTime="1e300"', s)),
    "ssv-out-of-range": lambda b, d: _write(d, [(i, x.decode().replace(
        '<ssv:Parameter name="link1.mass">\n      <ssv:Real value="10.0"', '<ssv:Parameter name="link1.mass">\n'
        '      <ssv:Real value="-10.0"').encode() if i.filename == "resources/plant.ssv" else x)
        for i, x in _members(b)]),
}


def _error_lines(err: str) -> list[str]:
    """stderr without the 'building ID into DIR' lines a stale build folder adds (the FMUs are then rebuilt)."""
    return [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("building ")]


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


@pytest.fixture
def sandbox(tmp_path, monkeypatch):
    """tmp_path/deep/a/b/c is the working folder, .../c/tmp the temporary folder (so '../..' stays inside)."""
    cwd = tmp_path / "deep" / "a" / "b" / "c"
    tmp = cwd / "tmp"
    tmp.mkdir(parents=True)
    monkeypatch.chdir(cwd)
    monkeypatch.setenv("TMPDIR", str(tmp))
    monkeypatch.setattr(tempfile, "tempdir", None)       # re-read TMPDIR
    return tmp_path, cwd, tmp


@pytest.mark.parametrize("engine", ["fmpy", "libcosim"])
@pytest.mark.parametrize("case", sorted(CRAFTED))
def test_crafted_archive_is_refused_and_writes_nothing(case, engine, base, sandbox, capfd):
    root, cwd, tmp = sandbox
    crafted = CRAFTED[case](base, root / f"{case}.ssp")
    before = _tree(root)
    rc = cli.main(["run", str(crafted), "--engine", engine, "--out", str(cwd / "out"), "--no-progress"])
    err = capfd.readouterr().err
    assert rc == 2, err
    lines = _error_lines(err)
    assert len(lines) == 1 and lines[0].startswith("rnsfmu: error:") and "Traceback" not in err, err
    new = _tree(root) - before
    assert not [p for p in new if not p.startswith(str((cwd / "out").relative_to(root)))], new
    assert list(tmp.iterdir()) == [], f"{case}: the temporary folder is not empty"
    assert not Path("/tmp/rnsfmu-evil-in-fmu.txt").exists()
    print(f"\n[{case} on {engine}] {lines[0][:160]}")


def test_each_crafted_archive_is_refused_for_its_own_reason(base, tmp_path):
    expect = {
        "component-dotdot": "component name '../../x' is not allowed",
        "component-absolute": "is not allowed",
        "component-separator": "component name 'a/b' is not allowed",
        "component-dot-fmu": "component name 'plant.fmu' is not allowed",
        "member-dotdot": "'..' path part",
        "member-absolute": "an absolute path",
        "member-backslash": "a backslash",
        "member-symlink": "is a symbolic link",
        "member-duplicate": "would be the same file on disk",
        "member-case-collision": "would be the same file on disk",
        "member-file-and-folder": "is a file and also a folder",
        "fmu-member-dotdot": "rnsfmu_plant.fmu: member '../../../evil.txt'",
        "fmu-member-absolute": "an absolute path",
        "member-too-large": "bytes uncompressed, more than",
        "entity-in-algorithm": "DOCTYPE",
        "tiny-step": "communication steps, more than",
        "huge-stop": "communication steps, more than",
        "ssv-out-of-range": "plant.link1.mass = -10.0 is outside the range [1e-06, inf]",
    }
    assert set(expect) == set(CRAFTED)
    for case, message in expect.items():
        with pytest.raises(SSPError) as exc:
            runner.simulate(CRAFTED[case](base, tmp_path / f"{case}.ssp"))
        assert message in str(exc.value), f"{case}: {exc.value}"


def test_read_stops_at_its_limit(base):
    with zipfile.ZipFile(base) as z:
        with pytest.raises(SSPError, match="expands beyond 100 bytes"):
            archive.read(z, PLANT_FMU, "base.ssp", limit=100)


def test_extract_refuses_an_existing_folder(base, tmp_path):
    (tmp_path / "x").mkdir()
    with zipfile.ZipFile(base) as z, pytest.raises(FileExistsError):
        archive.extract(z, tmp_path / "x", "base.ssp")


def test_a_valid_archive_still_runs_on_both_engines(base, sandbox):
    root, cwd, tmp = sandbox
    for engine in ("fmpy", "libcosim"):
        assert cli.main(["run", str(base), "--engine", engine, "--out", str(cwd / engine), "--no-progress"]) == 0
        assert list(tmp.iterdir()) == []


# --------------------------------------------------------------------------- clean errors

@pytest.mark.parametrize("assignment, message", [
    ("theta0_deg=[0,0,0]", "singular configuration"),
    ("substep=1e-12", "substep = 1e-12 s is outside its valid range"),
    ("stop_time=1e9", "more than the 2,000,000"),
    ("link1.mass=-10", "link1.mass = -10.0 kg is outside its valid range [1e-06, inf] kg"),
    ("mass=0", "unknown parameter 'mass'"),
    ("link2.mass=0", "link2.mass = 0.0 kg is outside"),
    ("joint2.origin_x=0", "joint2.origin_x = 0.0 m is outside its valid range [1e-06, inf] m"),
    ("ee.offset_x=-1", "ee.offset_x = -1.0 m is outside"),
    ("surface.stiffness=0", "surface.stiffness = 0.0 N/m is outside"),
    ("surface.damping=-1", "surface.damping = -1.0 N.s/m is outside"),
    ("base.mass=0", "base.mass = 0.0 kg is outside"),
    ("fb_mode=7", "fb_mode = 7.0 is outside its valid range [0, 2]"),
    ("fb_mode=0.5", "fb_mode = 0.5 must be an integer"),
    ("kp=-5", "kp = -5.0 1/s2 is outside its valid range [0, inf]"),
    ("link1.ixx=5", "triangle inequality"),
    ("durations=0,3", "traj.duration1 = 0.0 s is outside"),
])
@pytest.mark.parametrize("engine", ["fmpy", "libcosim", "reference"])
def test_bad_values_are_refused_before_any_fmu_runs(assignment, message, engine, tmp_path, capsys):
    rc = cli.main(["run", "study1-rns", "--engine", engine, "--set", assignment, "--out", str(tmp_path),
                   "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and len(_error_lines(err)) == 1, err
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("assignment", ["kp=1e300", "theta_dot0=1e6,0,0"])
def test_a_run_that_fails_in_the_fmus_exits_1_with_one_line(assignment, fmus, tmp_path, capsys):
    rc = cli.main(["run", "study1-rns", "--set", assignment, "--set", "stop_time=0.1", "--out", str(tmp_path),
                   "--no-progress"])
    err = capsys.readouterr().err
    lines = _error_lines(err)
    assert rc == 1 and len(lines) == 1 and lines[0].startswith("rnsfmu: error: component "), err
    assert "Traceback" not in err
    header = (tmp_path / "study1-rns.partial.csv").read_text().splitlines()[0]
    assert header.startswith("t,")                               # the rows so far (maybe none), named partial


def test_a_run_failing_before_its_first_row_gives_an_empty_table(base):
    from types import SimpleNamespace
    from rnsfmu.families.planar.system import table
    raw = runner.simulate(base, stop=0.002)
    t = table(SimpleNamespace(time=raw.time[:0], columns=raw.columns, data=raw.data[:0], parameters=raw.parameters))
    assert len(t) == 0 and t.columns[0] == "t"


def test_rows_are_recorded_as_the_run_goes():
    rows = runner._Rows(3)
    assert rows.array().shape == (0, 3) and rows.blocks == []
    for k in range(runner._Rows.BLOCK + 5):
        rows.append(np.full(3, k))
    a = rows.array()
    assert a.shape == (runner._Rows.BLOCK + 5, 3) and a[-1, 0] == runner._Rows.BLOCK + 4
    assert len(rows.blocks) == 2


def test_libcosim_child_timeout_is_a_run_error(base):
    from rnsfmu.ssp.cosim import simulate_libcosim
    with pytest.raises(SSPRunError, match="did not finish within 0.01 s"):
        simulate_libcosim(base, timeout=0.01)


def test_malformed_scenarios_file(tmp_path, monkeypatch):
    from rnsfmu import scenarios
    (tmp_path / "scenarios.toml").write_text("[defaults\nstop_time = ")
    monkeypatch.setattr(scenarios.resources, "files", lambda pkg: tmp_path)
    scenarios._raw_file.cache_clear()
    try:
        with pytest.raises(ScenarioError, match="scenarios.toml: not a readable TOML file"):
            load_scenario("study1-rns")
        (tmp_path / "scenarios.toml").write_text("scenarios = 3\n[defaults]\n")
        scenarios._raw_file.cache_clear()
        with pytest.raises(ScenarioError, match=r"needs a \[defaults\] table"):
            scenarios.scenario_names()
    finally:
        scenarios._raw_file.cache_clear()


def test_sigterm_removes_the_temporary_folder(fmus, base, tmp_path):
    """A run killed by SIGTERM exits 143 and leaves no rnsfmu-ssp-* folder behind."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    slow = build_ssp(load_scenario("study1-os", stop_time=600.0), Path(next(iter(fmus.values()))).parent, tmp_path)
    env = dict(os.environ, TMPDIR=str(tmp))
    p = subprocess.Popen([sys.executable, "-m", "rnsfmu.cli", "run", str(slow), "--out", str(tmp_path / "out"),
                          "--no-progress"], env=env, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not list(tmp.glob("rnsfmu-ssp-*/component2")) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert list(tmp.glob("rnsfmu-ssp-*")), "the run never started"
        time.sleep(0.5)                                 # into the stepping loop
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 128 + signal.SIGTERM, err
    assert "terminated" in err and "Traceback" not in err, err
    assert list(tmp.iterdir()) == []
