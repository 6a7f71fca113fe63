"""The 6-PGK parallel robot: parameters (TOML), kinematics (1)-(2), dynamics (3)-(4), trajectories and :class:`Robot`;
the identification regressor and excitation series (``excitation``) and the grey-box inverse model (``hybrid``)."""

from symbolic.pgk6.parameters import ParameterError, RobotParameters, default_parameters_path, load_parameters
from symbolic.pgk6.robot import Robot
from symbolic.pgk6.trajectories import TRAINING_INDEX, Trajectory, paper_trajectories

__all__ = ["Robot", "RobotParameters", "ParameterError", "load_parameters", "default_parameters_path", "Trajectory",
           "paper_trajectories", "TRAINING_INDEX"]
