"""plan(): validate, warm-start, solve (jit + vmap over paths), certify, repair.

The solve of one path is an augmented-Lagrangian run with Newton inner steps; with RMS limits
it is preceded by the peak-only problem on the same grid, whose solution and multipliers start
the full problem (peak + RMS, eq. 15), in the same compiled program. Every path is then
rebuilt in float64 and certified (certify.py, independent of the solver's model).
A path that misses the 0.1% tolerance is slowed down uniformly by the smallest
factor (bisection, <= MAX_SLOWDOWN) that certifies it, reported in ``time_scale``.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Iterator, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np
import jax
import jax.numpy as jnp

from . import diff as _diff
from .cache import exported_call
from .certify import Certificate, certify, certify_many
from .limits import Limits, LimitsError, check_positions, check_rest_feasible
from .problem import hessian, nlp
from .problem.grid import Grid
from .robot import payload as _payload
from .robot.model import Robot
from .solver import alm
from .trajectory import Trajectory

#: largest uniform slow-down tried to repair a path that just misses certification
MAX_SLOWDOWN = 1.05

CERTIFIED = "certified"
INFEASIBLE = "infeasible"
NOT_CONVERGED = "not_converged"


@dataclasses.dataclass(frozen=True)
class PathResult:
    """The outcome for one path."""

    T: float  # s (NaN when infeasible)
    status: str  # "certified" or the failure's name
    trajectory: Optional[Trajectory]
    certificate: Optional[Certificate]
    reason: str = ""  # why the path failed (worst constraint and ratio, or the infeasibility)
    converged: bool = False
    time_scale: float = 1.0  # > 1 when the path was slowed down to certify
    outer_iterations: int = 0
    inner_iterations: int = 0  # Newton steps of the full problem
    warm_start_iterations: int = 0  # those of its peak-only stage (0 without)

    @property
    def certified(self) -> bool:
        return self.status == CERTIFIED


@dataclasses.dataclass(frozen=True)
class PlanResult:
    """Results of a batch of paths (``plan`` returns a PathResult for a single path)."""

    paths: tuple

    @property
    def T(self) -> np.ndarray:
        return np.array([p.T for p in self.paths])

    @property
    def status(self) -> list:
        return [p.status for p in self.paths]

    @property
    def trajectory(self) -> list:
        return [p.trajectory for p in self.paths]

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, i) -> PathResult:
        return self.paths[i]

    def save(self, path) -> None:
        """Write the batch npz of docs/files.md (failed paths: NaN-filled arrays; ``payload``: the paths' payload JSON)."""
        ok = [p.trajectory for p in self.paths if p.trajectory is not None]
        if not ok:
            raise ValueError("no path has a trajectory to save")
        ref = ok[0]
        out = {}
        for key in ("t", "q", "qd", "qdd", "tau"):
            shape = getattr(ref, key).shape
            out[key] = np.stack([getattr(p.trajectory, key) if p.trajectory is not None else np.full(shape, np.nan)
                                 for p in self.paths])
        out["waypoint_index"] = np.stack([ref.waypoint_index] * len(self.paths))
        out["T"] = self.T
        out["status"] = np.array(self.status)
        out["joint_names"] = np.array(ref.joint_names)
        if ref.payload:  # the same for every path of a batch
            import json

            from .robot.payload import payloads_to_list

            out["payload"] = np.array(json.dumps(payloads_to_list(ref.payload)))
        np.savez(path, **out)


def check_warm_start(warm_start) -> None:
    """Raise ValueError unless ``warm_start`` is True or False."""
    if not isinstance(warm_start, bool):
        raise ValueError(f"warm_start must be True or False, got {warm_start!r}")


def _validate_waypoints(robot: Robot, W) -> np.ndarray:
    W = np.asarray(W, dtype=float)
    if W.ndim not in (2, 3):
        raise ValueError(f"waypoints must have shape (N+1, n) or (B, N+1, n), got {W.shape}")
    if W.shape[-1] != robot.n:
        raise ValueError(f"waypoints have {W.shape[-1]} joints, robot {robot.name} has {robot.n}")
    if W.shape[-2] < 2:
        raise ValueError(f"a path needs at least 2 waypoints, got {W.shape[-2]}")
    if W.ndim == 3 and W.shape[0] == 0:
        raise ValueError("empty batch of paths")
    if not np.all(np.isfinite(W)):
        raise ValueError("waypoints contain NaN or inf")
    return W


def infeasibility(robot, limits: Limits, W) -> str:
    """Why no trajectory can meet ``limits`` on path W (N+1, n), or '' when none is found.

    Necessary conditions only: every waypoint inside the position limits, and the
    robot able to rest at the start and end pose (gravity torque within the torque
    peak and every torque RMS window, which the rest before 0 and after T fills), holding
    the payload of the first and of the last segment when ``robot`` carries payloads.
    """
    try:
        _check_feasible(robot, limits, np.asarray(W, dtype=np.float64)[None])
    except LimitsError as e:
        return str(e)
    return ""


def infeasibilities(robot, limits: Limits, W) -> list:
    """`infeasibility` of each path of W (B, N+1, n): one check of the whole batch (one inverse-dynamics
    call per payload), then path by path only if some path fails it, for its message."""
    W = np.asarray(W, dtype=np.float64)
    try:
        _check_feasible(robot, limits, W)
    except LimitsError:
        return [infeasibility(robot, limits, Wp) for Wp in W]
    return [""] * len(W)


def _check_feasible(robot, limits: Limits, W) -> None:
    """Raise `LimitsError` unless every path of W (B, N+1, n) meets the conditions of `infeasibility`
    (the message names the waypoint and pose as for one path when B = 1)."""
    check_positions(limits, W[0] if len(W) == 1 else W, _payload.base_robot(robot))
    if isinstance(robot, _payload.LoadedRobot):
        for label, k, poses in (("start", 0, W[:, 0]), ("end", robot.N - 1, W[:, -1])):
            held = "with its payload" if robot.payloads[k] is not None else "empty"
            check_rest_feasible(_payload.segment_robot64(robot, k), limits, poses, [f"the {label} pose ({held})"] * len(W))
    else:
        check_rest_feasible(robot, limits, W[:, [0, -1]].reshape(-1, W.shape[-1]), ["the start pose", "the end pose"] * len(W))


class Solution(NamedTuple):
    """Raw solver output for a batch (leading axis B on every field)."""

    x: jax.Array  # (B, size) decision vectors of the full problem (nlp.Layout)
    d0: jax.Array  # (B, N) initial durations that scale x's log durations (s)
    multipliers: jax.Array  # (B, m) ALM multipliers of nlp.constraint_values at x
    temperature: jax.Array  # (B,) smoothing temperature of the last outer iteration
    converged: jax.Array  # (B,) bool
    violation: jax.Array  # (B,) max scaled constraint violation
    outer_iterations: jax.Array  # (B,) of the full problem
    inner_iterations: jax.Array  # (B,) inner iterations of the full problem
    warm_start_iterations: jax.Array  # (B,) Newton steps of the peak-only stage (0: skipped)


def _solve_alm(robot, layout: nlp.Layout, limits, W, d0, x0, opts: alm.ALMOptions, rms_weight=1.0,
               outer_iterations=None, multipliers0=None, newton_gtol=None) -> alm.ALMResult:
    """The augmented-Lagrangian solve of one path's NLP (``layout``, waypoints W) from x0, its RMS rows
    times ``rms_weight`` (0: the peak-only problem, with the same shapes), in at most
    ``outer_iterations`` outer iterations (default ``opts.outer_iterations``), from multipliers
    ``multipliers0`` (default 0), its Newton subproblems to ``newton_gtol`` (default ``opts.newton_gtol``)."""
    f = lambda x: nlp.objective(layout, x, W, d0, limits)
    g = lambda x, temp: nlp.constraint_values(layout, x, W, d0, robot, limits, temp, rms_weight)
    d = lambda x, lam, rho, temp, width: hessian.merit_derivatives(layout, x, W, d0, robot, limits, temp, lam, rho,
                                                                   hessian.coupled_rows(layout), width, rms_weight)
    return alm.solve(f, g, d, x0, opts, outer_iterations, multipliers0, newton_gtol)


def _solve_in_stages(robot, layout: nlp.Layout, limits, W, d0, x0, opts: alm.ALMOptions):
    """The peak-only problem from x0 (``opts.warm_start_outer_iterations`` outer iterations, its Newton
    subproblems to ``opts.warm_start_gtol``), then the full
    one from its solution and multipliers, by one compiled solve (a scan over the RMS rows' weight, 0 then
    1): the Newton step's warm start. Starting from the stage's multipliers instead of 0 took 567
    instead of 698 steps on 6 set-B paths, T 0.0000-0.023% shorter, and 699 instead of 671 on 6 set-A
    paths, T within 0.0001% (two outer iterations in the stage; one _solve_batch call per path, paths
    0-5 of benchmarks/planner_vs_ipopt.py). On the first 20 set-B paths of
    10 waypoints it found T within 0.121% of IPOPT's where the Newton step from rest ended 2.7% and
    4.0% above on two (benchmarks/results/newton_staged_ur5_B_20.md). Returns (the full problem's
    ALMResult, the peak-only stage's Newton steps)."""

    def stage(start, args):
        (x, lam), (rms_weight, outer_iterations, gtol) = start, args
        r = _solve_alm(robot, layout, limits, W, d0, x, opts, rms_weight, outer_iterations, lam, gtol)
        return (r.x, r.multipliers), r

    stages = (jnp.asarray([0.0, 1.0], W.dtype), jnp.asarray([opts.warm_start_outer_iterations, opts.outer_iterations]),
              jnp.asarray([opts.warm_start_gtol, opts.newton_gtol], W.dtype))
    m = jax.eval_shape(lambda x: nlp.constraint_values(layout, x, W, d0, robot, limits, 1.0), x0).shape[0]
    _, rs = jax.lax.scan(stage, (x0, jnp.zeros(m, x0.dtype)), stages)
    return jax.tree_util.tree_map(lambda a: a[1], rs), rs.inner_iterations[0]


@functools.partial(jax.jit, static_argnames=("grid", "opts", "warm_start", "mesh"))
def _solve_batch(robot, limits, W, grid: Grid, opts: alm.ALMOptions, warm_start: bool,
                 mesh: Optional[jax.sharding.Mesh] = None, active=None) -> Solution:
    """Batched solve of the full problem (peak-only warm start): W (B, N+1, n) -> Solution.

    ``active`` (B,) bool: paths to solve (default all); the others (a batch's padding) get a zero
    Solution, at no cost when the paths are solved one after the other.

    The paths are solved together (``vmap``) on an accelerator and one after the other
    (``lax.map``) on a CPU: together, every path steps until the slowest has converged and the
    batch's arrays outgrow the CPU's caches (benchmarks/results/archive/profile_eval.md). With ``mesh`` (one
    axis, "paths") every device solves its share of the paths (B a multiple of its size).
    """

    def one(Wp):
        d0 = nlp.initial_durations(Wp, limits)
        full = nlp.Layout(grid, robot.n)
        x0 = jnp.zeros(full.size, Wp.dtype)
        if warm_start and nlp.has_rms(limits):
            r, warm = _solve_in_stages(robot, full, limits, Wp, d0, x0, opts)
        else:
            r, warm = _solve_alm(robot, full, limits, Wp, d0, x0, opts), jnp.asarray(0)
        return Solution(r.x, d0, r.multipliers, r.temperature, r.converged, r.violation,
                        r.outer_iterations, r.inner_iterations, warm)

    def one_if(args):
        Wp, act = args
        skip = lambda Wp: jax.tree_util.tree_map(jnp.zeros_like, jax.eval_shape(one, Wp))
        return jax.lax.cond(act, one, skip, Wp)

    def solve(W, act):
        return jax.lax.map(one_if, (W, act)) if jax.default_backend() == "cpu" else jax.vmap(one_if)((W, act))

    act = jnp.ones(W.shape[0], bool) if active is None else jnp.asarray(active, bool)
    if mesh is None:
        return solve(W, act)
    paths = jax.sharding.PartitionSpec("paths")
    return jax.shard_map(solve, mesh=mesh, in_specs=(paths, paths), out_specs=paths, check_vma=False)(W, act)


def _trajectories64(robot, limits, grid, sol: Solution, W) -> list:
    """The executed trajectories of solutions sol (b paths) through W (b, N+1, n), rebuilt in float64
    NumPy (waypoints re-projected), their torques by one inverse-dynamics call. A diverged x gives
    non-finite values without NumPy's warnings: the certificate names them."""
    f64 = lambda a: np.asarray(a, np.float64)
    layout = nlp.Layout(grid, robot.n)
    intervals = np.asarray(grid.intervals, float)[grid.segment]
    with np.errstate(over="ignore", invalid="ignore"):
        decoded = [nlp.decode(layout, f64(x), f64(Wp), f64(d0), limits, np) for x, Wp, d0 in zip(sol.x, W, sol.d0)]
        h = np.stack([durations[grid.segment] / intervals for durations, _, _ in decoded])
        u = np.stack([u for _, _, u in decoded])
        return Trajectory.from_motions(robot, np.asarray(W)[:, 0], h, u, grid.waypoint_index)


def _certify_or_repair(robot, limits, W, traj: Trajectory, cert: Certificate):
    """(trajectory, certificate, time_scale): ``traj`` with its certificate ``cert``, or the smallest
    slow-down <= MAX_SLOWDOWN that certifies it."""
    if cert.certified or cert.status != "violates_limits":
        return traj, cert, 1.0
    slow = traj.time_scaled(robot, MAX_SLOWDOWN)
    slow_cert = certify(robot, limits, W, slow)
    if not slow_cert.certified:
        return traj, cert, 1.0
    lo, hi, best = 1.0, MAX_SLOWDOWN, (slow, slow_cert)
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        cand = traj.time_scaled(robot, mid)
        c = certify(robot, limits, W, cand)
        if c.certified:
            hi, best = mid, (cand, c)
        else:
            lo = mid
    return best[0], best[1], hi


def _exported_solver(grid, options, warm_start):
    """(name, fn, static) of the one-device batched solve for cache.exported_call: fn(robot, limits,
    W, active) -> Solution."""
    def solve(robot, limits, W, active):
        return _solve_batch(robot, limits, W, grid, options, warm_start, None, active)

    return "solve_batch", solve, (grid, options, warm_start)


def _solve_exported(robot, limits, W, grid, options, warm_start, active) -> Solution:
    """`_solve_batch` on one device by its program kept on disk (`cache.exported_call`; traced inputs, or
    the compilation cache off: `_solve_batch` itself). `plan` and a differentiable solve with the same
    settings and shapes share it."""
    return Solution(*exported_call(*_exported_solver(grid, options, warm_start), robot, limits, W, active))


def _solve_padded(robot, limits, W, grid, options, warm_start, dtype, size: int) -> Solution:
    """Solve paths W (b, N+1, n), b <= size, as one call of fixed batch ``size``.

    The batch is padded with copies of its first path (one compile per size), which are not
    solved, and, with several local devices, sharded over them along the path axis.
    """
    b = W.shape[0]
    devices = jax.local_devices()
    size = -(-size // len(devices)) * len(devices)  # a multiple of the device count
    Wp = np.concatenate([W, np.repeat(W[:1], size - b, axis=0)]) if size > b else W
    mesh = jax.sharding.Mesh(np.array(devices), ("paths",)) if len(devices) > 1 else None
    with jax.enable_x64(dtype == jnp.float64):
        W, active = jnp.asarray(Wp, dtype), jnp.asarray(np.arange(Wp.shape[0]) < b)
        if mesh is None:
            sol = _solve_exported(robot, limits, W, grid, options, warm_start, active)
        else:
            sol = _solve_batch(robot, limits, W, grid, options, warm_start, mesh, active)
        sol = jax.device_get(sol)
    return jax.tree_util.tree_map(lambda a: a[:b], sol)


def _path_results(robot, limits, grid, sol: Solution, W) -> list:
    """Rebuild the paths of a solution in float64, certify them (repair if cheap) and name their status."""
    trajectories = _trajectories64(robot, limits, grid, sol, W)
    results = []
    for j, (traj, cert) in enumerate(zip(trajectories, certify_many(robot, limits, W, trajectories))):
        traj, cert, scale = _certify_or_repair(robot, limits, W[j], traj, cert)
        converged = bool(sol.converged[j])
        status = CERTIFIED if cert.certified else (NOT_CONVERGED if not converged else cert.status)
        reason = "" if cert.certified else f"{cert.worst} at {cert.worst_ratio:.4f} x its limit"
        results.append(PathResult(traj.T, status, traj, cert, reason, converged, scale,
                                  int(sol.outer_iterations[j]), int(sol.inner_iterations[j]),
                                  int(sol.warm_start_iterations[j])))
    return results


class Progress:
    """A tqdm bar of ``total`` ``unit`` s when ``progress``, else nothing; a context manager either way."""

    def __init__(self, progress: bool, total: int, desc: str, unit: str):
        self.bar = None
        if progress:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, unit=unit, desc=desc)

    def update(self, count: int = 1):
        if self.bar is not None:
            self.bar.update(count)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.close()


def plan_chunks(
    robot: Robot,
    limits: Limits,
    W,
    intervals_per_segment: Union[int, Sequence[int]] = 10,
    *,
    chunk_size: int = 64,
    warm_start: bool = True,
    dtype=jnp.float64,
    options: alm.ALMOptions = alm.ALMOptions(),
    progress: bool = False,
    payload=None,
    batch_size: Optional[int] = None,
) -> Iterator[Tuple[np.ndarray, PlanResult]]:
    """Plan a batch W (B, N+1, n) in chunks of ``chunk_size`` paths; yields (indices, PlanResult) per chunk.

    Every chunk is solved with the same batch shape (the last one padded), so the
    solve compiles once; memory stays bounded by one chunk whatever B is (W may be
    a memory-mapped array). ``progress`` shows a tqdm bar over the paths. ``payload``: as for
    :func:`plan`, the same for every path. batch_size: that batch shape (default
    min(chunk_size, B)); a larger one lets a call with fewer paths reuse the solver compiled for
    it (on a CPU the padding costs no solve).
    """
    limits.validate(robot)
    check_warm_start(warm_start)
    if np.ndim(W) != 3:
        raise ValueError(f"a batch of paths must have shape (B, N+1, n), got {np.shape(W)}")
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    B = W.shape[0]
    step = min(chunk_size, B)
    size = step if batch_size is None else batch_size
    if size < step:
        raise ValueError(f"batch_size must be >= min(chunk_size, B) = {step}, got {batch_size}")
    grid = Grid.make(intervals_per_segment, W.shape[1] - 1)
    robot = _payload.load(robot, payload, grid.N)
    if limits.tool_speed is not None:
        limits.tool_speed.check_segments(grid.N)
    with Progress(progress, B, "planning", "path") as bar:
        for first in range(0, B, step):
            Wc = _validate_waypoints(robot, np.asarray(W[first:first + step]))
            reasons = infeasibilities(robot, limits, Wc)
            results = [PathResult(np.nan, INFEASIBLE, None, None, reason=r) for r in reasons]
            todo = [i for i, r in enumerate(reasons) if not r]
            if todo:
                sol = _solve_padded(robot, limits, Wc[todo], grid, options, warm_start, dtype, size)
                for i, r in zip(todo, _path_results(robot, limits, grid, sol, Wc[todo])):
                    results[i] = r
            bar.update(len(Wc))
            yield np.arange(first, first + len(Wc)), PlanResult(tuple(results))


def plan(
    robot: Robot,
    limits: Limits,
    W,
    intervals_per_segment: Union[int, Sequence[int]] = 10,
    *,
    warm_start: bool = True,
    dtype=jnp.float64,
    options: Optional[alm.ALMOptions] = None,
    chunk_size: Optional[int] = None,
    progress: bool = False,
    payload=None,
) -> Union[PathResult, PlanResult]:
    """Time-optimal trajectory through waypoints W under every limit of ``limits``.

    W: (N+1, n) one path -> PathResult; (B, N+1, n) a batch -> PlanResult.
    warm_start: True starts the full problem, when it has RMS limits, from the solution of the
    peak-only one on the same grid, by the same compiled solve; False starts from rest-to-rest
    durations, as the solve does without RMS limits.
    options: the solver's settings (:class:`~totgc_jax.solver.alm.ALMOptions`); default ``ALMOptions()``,
    and under a JAX transformation ``diff.GRADIENT_OPTIONS`` (tighter tolerances).
    dtype: float64 (default) or float32 for the solve; the result is always
    rebuilt and certified in float64. chunk_size: solve a batch in chunks of this
    many paths (one compile; see :func:`plan_chunks`), default all at once; with
    several local devices each chunk is sharded over them. Raises ValueError on
    malformed input; limits no trajectory can meet give status "infeasible" with
    the reason.

    payload: what the arm carries, one entry per segment (segment i runs from W[i-1] to W[i]):
    a list of N `Payload` or None (a package picked at waypoint k and placed at waypoint j rides on
    segments k+1..j), or one `Payload` for every segment; default none. Every torque limit, the
    rest at the start and end pose (holding the first and the last segment's payload), the
    certificate and the trajectory (``trajectory.payload``) carry it.
    """
    if _diff.is_traced(robot, limits, W, payload):  # under jax.grad / jit / vmap: implicit differentiation (diff.py)
        return _diff.plan(robot, limits, W, intervals_per_segment, warm_start=warm_start, dtype=dtype, payload=payload,
                          options=_diff.GRADIENT_OPTIONS if options is None else options)
    limits.validate(robot)
    W = _validate_waypoints(robot, W)
    single = W.ndim == 2
    Wb = W[None] if single else W
    size = Wb.shape[0] if chunk_size is None else chunk_size
    options = alm.ALMOptions() if options is None else options
    results = []
    for _, chunk in plan_chunks(robot, limits, Wb, intervals_per_segment, chunk_size=size, warm_start=warm_start,
                                dtype=dtype, options=options, progress=progress, payload=payload):
        results.extend(chunk.paths)
    return results[0] if single else PlanResult(tuple(results))
