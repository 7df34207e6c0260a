"""totgc_jax: time-optimal trajectories under peak and continuous (RMS) limits, in JAX."""
from .robot import Robot, load_robot
from .limits import Limits, LimitsError
from .trajectory import Trajectory
from .certify import Certificate, certify
from .planner import PathResult, PlanResult, plan, plan_chunks
from .distributed import plan_ray  # imports ray only when called

__all__ = ["Robot", "load_robot", "Limits", "LimitsError", "Trajectory", "Certificate", "certify",
           "PathResult", "PlanResult", "plan", "plan_chunks", "plan_ray"]
__version__ = "0.1.0"
