"""rnsfmu bench's FMU rows through the runner's own instance wrapper (``ssp.instance.FmuInstance``: its raw calls and
fmpy's FMU2Slave, both checked against the CasADi plant inside the bench) and its whole-run rows: the runner's run
(load, instantiate, step) timed apart from the study's table made afterwards, and the stepping loop that ran."""
from __future__ import annotations

import io
from pathlib import Path

from rnsfmu import bench
from rnsfmu.families.planar.system import build_ssp


def test_plant_rows_through_the_runner_wrapper(fmus, tmp_path):
    rows = bench._plant_rows(fmus, 200, 1, tmp_path)        # asserts inside: every route gives the CasADi state
    assert {"FMU ctypes", "fmpy FMU2Slave"} <= set(rows) and all(len(v) == 1 and v[0] > 0 for v in rows.values())
    assert not any(p.name.startswith("ctypes") or p.name.startswith("fmpy") for p in tmp_path.rglob("*"))


def test_whole_run_row_times_the_runner_and_the_table_apart(fmus, tmp_path):
    path = build_ssp("study1-rns", Path(next(iter(fmus.values()))).parent, tmp_path)
    row = bench._study_rows(path, 1, ["fmpy-gs"])["fmpy-gs"]
    assert row["error"] is None, row
    assert len(row["walls"]) == len(row["stepping"]) == len(row["table"]) == 1 and row["loop"] == "c"
    assert 0 < row["stepping"][0] < row["walls"][0] and row["table"][0] > 0
    out = io.StringIO()
    bench.print_table({"machine": {"platform": "p", "cpu_count": 2, "python": "3", "casadi": "3"}, "laws": {},
                       "study": {"fmpy-gs": row | {"walls": [0.5], "stepping": [0.25], "table": [0.125]}}}, out)
    line = next(ln for ln in out.getvalue().splitlines() if ln.startswith("fmpy-gs"))
    assert line.split()[1:] == ["0.500", "0%", "12000", "12.0", "0.250", "24000", "24.0", line.split()[8], "0.125",
                                "c"], line


def test_sweep_scaling_rows_are_printed_and_documented():
    """The sweep rows (sweep.scaling's numbers) in the printed table and in docs/speed.md: both throughputs, the
    speedups against one worker and the target line; a sweep that could not run says why instead."""
    sw = {"scenario": "study1-rns", "samples": 16, "vary": ["k"], "rows": [
        {"workers": 1, "runs": 16, "load": 0.5, "wall_seconds": 8.0, "runs_per_second": 2.0, "speedup": 1.0,
         "mean_run_cpu_seconds": 0.45, "cpu_runs_per_second": 1 / 0.45, "cpu_speedup": 1.0, "cpu_share": 0.9},
        {"workers": 2, "runs": 16, "load": 1.5, "wall_seconds": 5.0, "runs_per_second": 3.2, "speedup": 1.6,
         "mean_run_cpu_seconds": 0.5, "cpu_runs_per_second": 4.0, "cpu_speedup": 1.8, "cpu_share": 0.8}]}
    base = {"machine": {"platform": "p", "cpu_count": 2, "python": "3", "casadi": "3", "date": "d",
                        "load_at_start": 0.5}, "laws": {}}
    out = io.StringIO()
    bench.print_table(base | {"sweep": sw}, out)
    text = out.getvalue()
    two = next(ln for ln in text.splitlines() if ln.startswith("2 worker(s)")).split()
    assert two[2:] == ["1.5", "5.00", "3.20", "1.60", "0.500", "4.00", "1.80", "80%"], two
    assert "wall 1.60x, CPU-based 1.80x" in text
    md = bench.speed_markdown(base | {"sweep": sw})
    assert "| 2 | 1.5 | 5.00 | 3.20 | 1.60 | 0.500 | 4.00 | 1.80 | 80% |" in md and "CPU-based 1.80x" in md
    out = io.StringIO()
    bench.print_table(base | {"sweep": {"error": "OSError: no cluster"}}, out)
    assert "sweep scaling: not run: OSError: no cluster" in out.getvalue()
