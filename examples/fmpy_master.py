"""A minimal fmpy master: the rnsfmu controller FMU on YOUR plant FMU (docs/using-the-fmus.md).

    python examples/fmpy_master.py CONTROLLER.fmu PLANT.fmu TRAJECTORY.fmu [STOP_TIME] > run.csv

Gauss-Seidel at the controller's 1 ms sampling period: at t_k the plant's outputs go to the controller, which
answers at once (direct feedthrough), and its torque is held by the plant over [t_k, t_k+1]. Edit WIRING when
your plant names its variables differently. Prints t, tau[1..n], f_normal as CSV.
"""
import sys

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

H = 1e-3                                                      # s: the controller's sampling period
N = 3                                                         # joints
WIRING = ([(f"theta[{k}]", f"theta[{k}]") for k in range(1, N + 1)]             # (plant output, controller input)
          + [(f"theta_dot[{k}]", f"theta_dot[{k}]") for k in range(1, N + 1)]
          + [("f_normal", "f_meas"), ("base_force_x", "base_force_x"), ("base_force_z", "base_force_z")])
REFERENCE = ["x_des", "v_des", "a_des", "f_des"]               # trajectory output = controller input
TORQUE = [f"tau[{k}]" for k in range(1, N + 1)]                # controller output = plant input


def start(path, name):
    md = read_model_description(path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu, {v.name: v.valueReference for v in md.modelVariables}


def main(controller_fmu, plant_fmu, trajectory_fmu, stop_time=1.0):
    (ctrl, c), (plant, p), (traj, r) = (start(controller_fmu, "controller"), start(plant_fmu, "plant"),
                                        start(trajectory_fmu, "trajectory"))
    print("t," + ",".join(TORQUE) + ",f_normal")
    for k in range(round(float(stop_time) / H) + 1):
        t = k * H
        ctrl.setReal([c[n] for n in REFERENCE], traj.getReal([r[n] for n in REFERENCE]))
        ctrl.setReal([c[i] for _, i in WIRING], plant.getReal([p[o] for o, _ in WIRING]))
        tau = ctrl.getReal([c[n] for n in TORQUE])
        plant.setReal([p[n] for n in TORQUE], tau)
        print(f"{t:.6f}," + ",".join(f"{v:.17g}" for v in tau) + f",{plant.getReal([p['f_normal']])[0]:.17g}")
        for fmu in (traj, ctrl, plant):
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=H)
    for fmu in (traj, ctrl, plant):
        fmu.terminate()
        fmu.freeInstance()


if __name__ == "__main__":
    main(*sys.argv[1:])
