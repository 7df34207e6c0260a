"""totgc_jax: time-optimal robot-arm trajectories under peak and continuous (RMS) actuator limits, in JAX.

The names a user calls live here: `load_robot`, `Limits` (with `ToolSpeed`), `Payload`, `plan`,
`certify` (`certify_many` for a batch), `Trajectory` and `enable_compilation_cache`. Gradients: `totgc_jax.diff`; PyTorch: `totgc_jax.torch.TOTGCLayer`
(imports torch; not imported by `import totgc_jax`).
"""
from .robot import Robot, load_robot
from .robot.payload import Payload, PayloadError
from .limits import Limits, LimitsError, ToolSpeed
from .trajectory import Trajectory
from .certify import Certificate, certify, certify_many
from .planner import PathResult, PlanResult, plan, plan_chunks
from .cache import enable_compilation_cache
from .distributed import plan_processes, plan_ray  # ray imported only when plan_ray is called

__all__ = ["Robot", "load_robot", "Payload", "PayloadError", "Limits", "LimitsError", "ToolSpeed", "Trajectory", "Certificate", "certify", "certify_many",
           "PathResult", "PlanResult", "plan", "plan_chunks", "plan_processes", "plan_ray", "enable_compilation_cache"]
__version__ = "0.1.0"
