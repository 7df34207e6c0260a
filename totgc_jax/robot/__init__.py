"""Robot models: the kinematic tree as a JAX pytree, its dynamics, built-in URDFs."""
from .model import Robot, robot_from_pinocchio
from .dynamics import inverse_dynamics, gravity, mass_matrix, forward_kinematics, joint_poses
from .library import BUILTIN, load_robot, pinocchio_model

__all__ = ["Robot", "robot_from_pinocchio", "inverse_dynamics", "gravity", "mass_matrix",
           "forward_kinematics", "joint_poses", "BUILTIN", "load_robot", "pinocchio_model"]
