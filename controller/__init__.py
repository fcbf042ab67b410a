"""Motion/force control laws (RNS-C, OS-C; planar and spatial), the task frame and the reference trajectory,
as casadi Functions."""
from .kinds import FB_MODES, KINDS
from .laws import INPUTS, OUTPUTS, Controller, build_controller, controller_parameters
from .spatial import build_spatial_controller, example_inputs, panda_law_functions
from .task import feedback, task_frame
from .trajectory import TrajectoryParameters, build_trajectory, trajectory_parameters

__all__ = ["Controller", "FB_MODES", "INPUTS", "KINDS", "OUTPUTS", "TrajectoryParameters", "build_controller",
           "build_spatial_controller", "build_trajectory", "controller_parameters", "example_inputs", "feedback",
           "panda_law_functions", "task_frame", "trajectory_parameters"]
