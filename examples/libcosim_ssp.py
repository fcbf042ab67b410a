"""Run a scenario's .ssp in libcosim (through libcosimpy), with nothing of rnsfmu (docs/importers/libcosim.md).

    rnsfmu build                       # writes BUILD/ssp/study1-rns.ssp (BUILD: see `rnsfmu build --help`)
    python examples/libcosim_ssp.py BUILD/ssp/study1-rns.ssp run.csv [STOP_TIME]

libcosim reads the step size from the .ssd's DefaultExperiment (its osp-step-size annotation, 1 ms), connects the
components as the .ssd says and applies the .ssv parameter sets. Its master is Jacobi (every FMU sees its inputs
of the previous step: the one-sample delay). Writes t, the plant's theta[1..3], f_normal and the torque as CSV.
"""
import sys

from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver

H_NS = 1_000_000                                       # ns: the .ssd's step size (1 ms)


def main(ssp, out_csv, stop_time=1.0):
    log_output_level(CosimLogLevel.ERROR)             # libcosim logs to stdout; keep only its errors
    ex = CosimExecution.from_ssp_file(ssp)
    slave = {s.name.decode(): s.index for s in ex.slave_infos()}
    ref = {(name, v.name.decode()): v.reference for name, i in slave.items() for v in ex.slave_variables(i)}
    observer = CosimObserver.create_last_value()
    ex.add_observer(observer)
    plant = ["theta[1]", "theta[2]", "theta[3]", "f_normal"]
    torque = ["tau[1]", "tau[2]", "tau[3]"]
    out = open(out_csv, "w")
    print("t," + ",".join(plant + torque), file=out)
    for k in range(1, round(float(stop_time) * 1e9 / H_NS) + 1):
        if not ex.step():
            sys.exit(f"libcosim stopped at step {k}")
        p = observer.last_real_values(slave["plant"], [ref["plant", n] for n in plant])
        u = observer.last_real_values(slave["controller"], [ref["controller", n] for n in torque])
        print(f"{k * H_NS / 1e9:.6f}," + ",".join(f"{v:.17g}" for v in list(p) + list(u)), file=out)
    out.close()


if __name__ == "__main__":
    main(*sys.argv[1:])
