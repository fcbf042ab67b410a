"""The benchmark runs in its quick mode (so it cannot rot); no time is asserted, only that every route ran
and that the numpy, C-harness, FMU and CasADi routes gave the same torque / state (checked inside the bench),
and that Pinocchio's C++ ABA and CRBA (the yardstick) gave Pinocchio's Python results. The table's ratios to ABA
and the target verdicts are checked on crafted numbers (fast)."""
import io

import pytest

from rnsfmu import bench
from rnsfmu.bench import PANDA_ABA_TARGETS, print_table, run_bench


@pytest.mark.slow
def test_bench_quick(fmus, tmp_path):
    out = io.StringIO()
    result = run_bench(quick=True, json_path=tmp_path / "bench.json", fmu_dir=next(iter(fmus.values())).parent,
                       engines=["fmpy-gs", "reference"], out=out)
    text = out.getvalue()
    for row in ("RNS-C law", "OS-C law", "plant step 1 ms"):
        assert set(result["laws"][row]) == {"C harness", "FMU ctypes", "fmpy FMU2Slave", "CasADi Python", "numpy"}
        assert row in text
    # this environment has the pin wheel and a C++ compiler: the yardstick must have run (and matched, inside)
    assert set(result["pinocchio"]) >= {"ABA", "CRBA"}, result["pinocchio"]
    for row in PANDA_ABA_TARGETS:
        assert row in result["panda"] and "x ABA: " in text
    assert all(r["error"] is None and r["walls"] for r in result["study"].values()), result["study"]
    assert (tmp_path / "bench.json").stat().st_size > 0


def _crafted(pinocchio):
    machine = {"platform": "crafted", "cpu_count": 2, "python": "3", "casadi": "3"}
    laws = {"RNS-C law": {"C harness": [1.0, 1.0, 1.0]}}
    panda = {"Panda RNS-C law": {"C harness": [2.0, 2.0, 2.0], "C harness -O1": [3.0, 3.0, 3.0]},  # 1.0x ABA
             "Panda OS-C law": {"C harness": [1.8, 1.8, 1.8]},                                      # 0.9x ABA
             "Panda plant step 1 ms": {"C harness": [8.0, 8.0, 8.0]}}                               # 4.0x ABA
    return {"machine": machine, "laws": laws, "panda": panda, "pinocchio": pinocchio}


def test_table_gives_each_panda_row_as_a_multiple_of_aba():
    out = io.StringIO()
    print_table(_crafted({"ABA": [2.0, 2.0, 2.0], "CRBA": [0.5, 0.5, 0.5], "compiler": "c++ -O3",
                          "pinocchio": "9.9"}), out)
    names = ("Pinocchio C++ CRBA", "Panda RNS-C law", "Panda OS-C law", "Panda plant step 1 ms")
    lines = {n: next(ln for ln in out.getvalue().splitlines() if ln.startswith(n)) for n in names}
    assert "0.25" in lines["Pinocchio C++ CRBA"]
    assert "1.00  <= 1.2x ABA: met" in lines["Panda RNS-C law"]
    assert "0.90  <= 0.8x ABA: MISSED" in lines["Panda OS-C law"]
    assert "4.00  <= 4x ABA: met" in lines["Panda plant step 1 ms"]
    assert "C harness -O1" in out.getvalue() and "1.50" in out.getvalue()        # 3 us / 2 us at -O2


def test_table_says_when_the_yardstick_is_unavailable(monkeypatch):
    out = io.StringIO()
    print_table(_crafted({"unavailable": "no C++ compiler (c++, g++ or $CXX)"}), out)
    text = out.getvalue()
    assert "Pinocchio C++         unavailable: no C++ compiler" in text
    assert "<= 1.2x ABA: no ABA" in text
    monkeypatch.setattr(bench, "_pinocchio_includes", lambda: (_ for _ in ()).throw(RuntimeError("no headers here")))
    assert bench.pinocchio_rows([0.0] * 7, [0.0] * 7, [0.0] * 7, 10, 1, None) == {"unavailable": "no headers here"}


def test_speed_page_from_the_json():
    """docs/speed.md's generator: the rows, the ratios to ABA and the verdicts of the crafted run."""
    result = _crafted({"ABA": [2.0, 2.0, 2.0], "CRBA": [0.5, 0.5, 0.5], "compiler": "c++ -std=c++17 -O3",
                       "pinocchio": "9.9"})
    result["machine"] |= {"load_at_start": 3.31, "date": "2026-12-22"}
    result["panda_study"] = {"fmpy-gs": {"walls": [0.5, 0.5, 0.5], "stepping": [0.25] * 3, "maxrss_kb": 2048,
                                         "error": None, "steps": 15000, "seconds": 15.0, "table": [0.75] * 3,
                                         "loop": "c"}}
    build = {"arm": "panda", "platforms": ["linux64"], "jobs": 2, "load_at_start": 1.0, "wall": 50.0, "cpu": 90.0,
             "target": 60.0, "fmus": [{"fmu": "rnsfmu_panda_plant", "seconds": 20.0, "codegen": 5.0,
                                       "compile_wall": 15.0, "compile": {"linux64": 28.0}}]}
    page = bench.speed_markdown(result, build)
    assert "load average 3.3 at the start" in page
    assert "| RNS-C law | 2 us | 1.00 | <= 1.2x: met |  | 3 us (1.50x) |" in page
    assert "| OS-C law | 1.8 us | 0.90 | <= 0.8x: missed |" in page
    assert "ABA 2 us, CRBA 0.5 us (0.25x ABA)" in page
    assert "0.50 s (30.0x real time) | 60,000 steps/s (60.0x real time), c loop | 0.75 s | 2 MB |" in page
    assert ">= 30x real time (whole run): met (30.0x)" in page
    assert "| rnsfmu_panda_plant | 20.0 | 5.0 | 15.0 | linux64 28.0 s |" in page
    missing = bench.speed_markdown(_crafted({"unavailable": "no C++ compiler"}))
    assert "unavailable in this run (no C++ compiler)" in missing and "<= 1.2x: no ABA" in missing
