"""totgc_jax: time-optimal trajectories under peak and continuous (RMS) limits, in JAX."""
from .robot import Robot, load_robot

__all__ = ["Robot", "load_robot"]
__version__ = "0.1.0"
