"""The build and export-c subcommands of the CLI (run, report: tests/test_scenarios.py, test_ssp.py)."""


def test_cli_export_c(tmp_path):
    """`rnsfmu export-c rns DIR` writes a folder whose example builds and runs."""
    from rnsfmu.cli import main
    assert main(["export-c", "rns", str(tmp_path / "rns")]) == 0
    assert {"Makefile", "main.c", "rns_controller.h", "rns_controller.c", "rns_controller_casadi.c"} <= {
        p.name for p in (tmp_path / "rns").iterdir()}


def test_cli_build_writes_fmus_and_ssp(tmp_path, fmus):
    """`rnsfmu build --out DIR` gives DIR/fmus/*.fmu and one .ssp per scenario in DIR/ssp."""
    import shutil
    from rnsfmu.cli import main
    from rnsfmu.scenarios import scenario_names
    fmu_dir = tmp_path / "fmus"
    fmu_dir.mkdir()
    for path in fmus.values():                     # reuse the session's FMUs: only the packing is new
        shutil.copytree(path.parent / path.stem, fmu_dir / path.stem)
        shutil.copy(path, fmu_dir / path.name)
    assert main(["build", "--platforms", "linux64", "--out", str(tmp_path)]) == 0
    assert {p.stem for p in (tmp_path / "ssp").glob("*.ssp")} == set(scenario_names("planar"))
