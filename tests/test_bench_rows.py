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
