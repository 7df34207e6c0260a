"""Property tests (hypothesis) of the limits JSON reader, the waypoint CSV/npy reader and the command line:
malformed structures, wrong types, huge and tiny numbers, empty files, binary garbage. Every input
ends in exit status 2 with one line on stderr and nothing written, or in a plan (exit 0 or 1, the
output written); never a traceback or another exit status.

The readers and checks run for real; the solver is replaced by a stub that returns a rest trajectory
through the waypoints (the planner has its own tests), except in the last test, where the real
planner meets valid inputs of extreme magnitude (the tiny problem of tests/test_ray.py).
"""
import contextlib
import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, example, given, settings, strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

import totgc_jax as tg  # noqa: E402
from totgc_jax.cli import main  # noqa: E402
from totgc_jax.planner import PathResult, PlanResult  # noqa: E402
from totgc_jax.problem.grid import Grid  # noqa: E402

QUIET = [HealthCheck.too_slow, HealthCheck.function_scoped_fixture]  # the fixtures hold for every example
#: examples per property (TOTGC_PROPERTY_EXAMPLES=1000 for a longer hunt; 40 keep the module under 30 s)
EXAMPLES = int(os.environ.get("TOTGC_PROPERTY_EXAMPLES", "40"))
FAST = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=QUIET, database=None)

ROBOT = tg.load_robot("ur5")
LIMITS = tg.Limits.default(ROBOT)
GOOD_LIMITS = LIMITS.to_dict()
GOOD_W = np.random.default_rng(7).uniform(-1.5, 1.5, size=(3, 6))


def rest_trajectory(W):
    W = np.asarray(W, float)
    N = len(W) - 1
    zeros = np.zeros((N, W.shape[1]))
    return tg.Trajectory(np.arange(N + 1.0), W, np.zeros_like(W), zeros, zeros, np.arange(N + 1), ROBOT.joint_names)


def fake_plan(robot, limits, W, K, **kwargs):
    """The solver stub: only ever given validated input (finite (N+1, n) waypoints inside the limits)."""
    W = np.asarray(W)
    assert W.ndim == 2 and W.shape[1] == robot.n and len(W) >= 2 and np.all(np.isfinite(W))
    assert W.dtype == np.float64
    limits.validate(robot)
    Grid.make(K, len(W) - 1)  # the problem's grid can be built
    return PathResult(float(len(W) - 1), "certified", rest_trajectory(W), None)


def fake_chunks(robot, limits, P, K, chunk_size, progress):
    for a in range(0, len(P), chunk_size):
        idx = np.arange(a, min(a + chunk_size, len(P)))
        yield idx, PlanResult(tuple(fake_plan(robot, limits, P[i], K) for i in idx))


@pytest.fixture(autouse=True)
def stub_solver(monkeypatch, request):
    if not request.node.name.startswith("test_real_planner"):
        monkeypatch.setattr(tg, "plan", fake_plan)
        monkeypatch.setattr(tg, "plan_chunks", fake_chunks)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("props")
    LIMITS.to_json(d / "limits.json")
    np.savetxt(d / "W.csv", GOOD_W, delimiter=",")
    np.save(d / "P.npy", np.stack([GOOD_W, GOOD_W[::-1]]))
    rest_trajectory(GOOD_W).save(d / "traj.npz")
    return d


def files_under(folder):
    return sorted(str(p.relative_to(folder)) for p in Path(folder).rglob("*"))


def run(argv, folder):
    """main(argv) in ``folder`` (cwd): (exit status, stdout, stderr); asserts the contract of exit statuses."""
    out, err = io.StringIO(), io.StringIO()
    before = files_under(folder)
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(argv)
    finally:
        os.chdir(cwd)
    out, err = out.getvalue(), err.getvalue()
    assert code in (0, 1, 2), (argv, code, err)
    if code == 2:
        assert len(err.strip().splitlines()) == 1 and err.startswith("totgc: error: "), (argv, err)
        assert files_under(folder) == before, (argv, err)  # nothing written on error
    return code, out, err


def plan_argv(folder, limits=None, waypoints=None, out="out.npz"):
    return ["plan", "--limits", str(limits or folder / "limits.json"), "--waypoints", str(waypoints or folder / "W.csv"),
            "--out", out, "--intervals-per-segment", "2"]


def assert_planned(code, out, folder, name="out.npz"):
    """Exit 0/1: the plan was written."""
    assert code in (0, 1) and (Path(folder) / name).is_file(), out


# ----------------------------------------------------------------------------- strategies

huge_ints = st.integers(min_value=-(10**400), max_value=10**400)
any_float = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([1e308, -1e308, 5e-324, 1e-300, 0.0, -0.0])
scalars = st.none() | st.booleans() | huge_ints | any_float | st.text(max_size=6)
json_values = st.recursive(scalars, lambda c: st.lists(c, max_size=7) | st.dictionaries(
    st.sampled_from(["lower", "upper", "peak", "rms", "whole", "2.0", "0", "-1", "nan", "1e400", "x"]) | st.text(max_size=4),
    c, max_size=4), max_leaves=16)


def leaf_paths(d, prefix=()):
    """Every key path of the limits dict (objects and leaves), lists' items included."""
    out = []
    items = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, list) else ()
    for k, v in items:
        out.append(prefix + (k,))
        out.extend(leaf_paths(v, prefix + (k,)))
    return out


PATHS = leaf_paths(GOOD_LIMITS)


@st.composite
def mutated_limits(draw):
    """The valid limits with one part replaced, removed, or scaled by a huge or tiny factor."""
    d = json.loads(json.dumps(GOOD_LIMITS))
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(PATHS))
        node = d
        try:
            for k in path[:-1]:
                node = node[k]
            old = node[path[-1]]
        except (KeyError, IndexError, TypeError):
            continue
        how = draw(st.sampled_from(["replace", "delete", "scale"]))
        if how == "delete" and isinstance(node, dict):
            del node[path[-1]]
        elif how == "scale" and isinstance(old, (int, float)) and not isinstance(old, bool):
            node[path[-1]] = old * float(f"1e{draw(st.integers(-330, 330))}")  # 1e330: inf
        else:
            node[path[-1]] = draw(json_values)
    return d


limits_files = (
    mutated_limits().map(lambda d: json.dumps(d).encode())
    | json_values.map(lambda v: json.dumps(v).encode())
    | st.binary(max_size=300)
    | st.text(max_size=100).map(lambda s: s.encode("utf-8", "surrogatepass"))
    | st.integers(1, 30000).map(lambda k: b"[" * k + b"]" * k)
    | st.just(b"")
)

csv_tokens = st.sampled_from(["0", "1", "-1.5", "1e400", "-1e-320", "5e-324", "nan", "inf", "", " ", "a", "0x1", "1_0",
                              "#", "1e308", "3.2", "-7", "\t"]) | st.floats().map(repr)
csv_text = st.lists(st.lists(csv_tokens, min_size=0, max_size=8).map(",".join), max_size=6).map("\n".join)
real_csv = hnp.arrays(np.float64, st.tuples(st.integers(0, 5), st.integers(0, 8)),
                      elements=st.floats(-4, 4) | any_float).map(
    lambda A: "\n".join(",".join(repr(x) for x in row) for row in A))
csv_files = (csv_text.map(str.encode) | real_csv.map(str.encode) | st.binary(max_size=300)
             | st.text(max_size=200).map(lambda s: s.encode("utf-8", "surrogatepass")) | st.just(b""))

dtypes = (hnp.floating_dtypes() | hnp.integer_dtypes() | hnp.unsigned_integer_dtypes() | hnp.complex_number_dtypes()
          | hnp.boolean_dtypes() | hnp.datetime64_dtypes() | hnp.byte_string_dtypes(max_len=3)
          | hnp.unicode_string_dtypes(max_len=3))
npy_arrays = dtypes.flatmap(lambda dt: hnp.arrays(dt, hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=7)))


def npy_bytes(A):
    buf = io.BytesIO()
    np.save(buf, A)
    return buf.getvalue()


@st.composite
def npy_files(draw):
    kind = draw(st.sampled_from(["array", "truncated", "npz", "garbage", "good-ish"]))
    if kind == "array":
        return npy_bytes(draw(npy_arrays))
    if kind == "truncated":
        b = npy_bytes(draw(npy_arrays))
        return b[:draw(st.integers(0, len(b)))]
    if kind == "npz":
        return npz_bytes()
    if kind == "good-ish":  # a valid path, then one value made huge, tiny or not finite
        W = GOOD_W.copy()
        W[draw(st.integers(0, 2)), draw(st.integers(0, 5))] = draw(any_float)
        return npy_bytes(W)
    return draw(st.binary(max_size=300))


def write(folder, name, content: bytes):
    p = Path(folder) / name
    p.write_bytes(content)
    return p


def plan_with_file(inputs, option, suffix, content):
    """`totgc plan` with ``content`` as the file of ``option`` (written beside the watched output folder):
    exit 2 with one line, or a plan."""
    with tempfile.TemporaryDirectory(dir=inputs) as tmp:
        f = write(inputs, f"{Path(tmp).name}{suffix}", content)
        try:
            code, out, err = run(plan_argv(inputs, **{option: f}), tmp)
        finally:
            f.unlink()
        if code != 2:
            assert_planned(code, out, tmp)


# ----------------------------------------------------------------------------- properties


# the failures found (fixed): an integer beyond float64, nesting deeper than Python's recursion limit, text and
# true/false read as numbers
@FAST
@given(content=limits_files)
@example(content=json.dumps({**GOOD_LIMITS, "torque": {"peak": [10**400] * 6}}).encode())
@example(content=b"[" * 100000 + b"]" * 100000)
@example(content=json.dumps({**GOOD_LIMITS, "velocity": {"peak": ["3.0"] * 6}}).encode())
@example(content=json.dumps({**GOOD_LIMITS, "velocity": {"peak": [True] * 6}}).encode())
def test_limits_json_reader(inputs, content):
    plan_with_file(inputs, "limits", ".json", content)


@FAST
@given(content=csv_files)
def test_waypoints_csv_reader(inputs, content):
    plan_with_file(inputs, "waypoints", ".csv", content)


def npz_bytes():
    buf = io.BytesIO()
    np.savez(buf, a=GOOD_W)
    return buf.getvalue()


# the failures found (fixed): an .npz archive named .npy (a traceback), a complex array (its imaginary part dropped)
@FAST
@given(content=npy_files(), batch=st.booleans())
@example(content=npz_bytes(), batch=False)
@example(content=npy_bytes(GOOD_W + 1j), batch=False)
@example(content=npy_bytes(np.stack([GOOD_W, GOOD_W]) + 1j), batch=True)
@pytest.mark.filterwarnings("error::numpy.exceptions.ComplexWarning")
def test_waypoints_and_paths_npy_reader(inputs, content, batch):
    with tempfile.TemporaryDirectory(dir=inputs) as tmp:
        w = write(inputs, f"{Path(tmp).name}.npy", content)
        try:
            if batch:
                argv = ["batch", "--limits", str(inputs / "limits.json"), "--paths", str(w), "--out", "out.npz",
                        "--chunk-size", "2"]
            else:
                argv = plan_argv(inputs, waypoints=w)
            code, out, err = run(argv, tmp)
        finally:
            w.unlink()
        if code != 2:
            assert_planned(code, out, tmp)


INPUTS = ["limits.json", "W.csv", "P.npy", "traj.npz"]


@st.composite
def trajectory_files(draw):
    """(suffix, bytes): a trajectory npz with fields replaced (any shape, dtype or value; waypoint indices out of
    range), or garbage under a trajectory suffix."""
    suffix = draw(st.sampled_from([".npz", ".json", ".csv"]))
    if suffix != ".npz" or draw(st.booleans()):
        return suffix, draw(st.binary(max_size=300) | json_values.map(lambda v: json.dumps(v).encode())
                            | st.just(json.dumps({"totgc_knots": draw(json_values)}).encode()))
    traj = rest_trajectory(GOOD_W)
    fields = {k: getattr(traj, k) for k in ("t", "q", "qd", "qdd", "tau", "waypoint_index")}
    fields["joint_names"] = np.array(traj.joint_names)
    for key in draw(st.lists(st.sampled_from(sorted(fields)), min_size=1, max_size=3, unique=True)):
        how = draw(st.sampled_from(["indices", "value", "array", "drop"]))
        if how == "indices" and key == "waypoint_index":
            fields[key] = np.array(draw(st.lists(st.integers(-(2**62), 2**62) | st.integers(-5, 5),
                                                 min_size=3, max_size=3)))
        elif how == "value" and fields[key].dtype.kind == "f":
            a = fields[key].copy()
            a.flat[draw(st.integers(0, a.size - 1))] = draw(any_float)
            fields[key] = a
        elif how == "drop":
            del fields[key]
        else:
            fields[key] = draw(npy_arrays)
    buf = io.BytesIO()
    np.savez(buf, **fields)
    return suffix, buf.getvalue()


def complex_trajectory_npz():
    traj, buf = rest_trajectory(GOOD_W), io.BytesIO()
    np.savez(buf, **{k: getattr(traj, k) for k in ("t", "qd", "qdd", "tau", "waypoint_index")}, q=traj.q + 1j)
    return buf.getvalue()


@FAST
@given(case=trajectory_files())
def test_check_trajectory_reader(inputs, case):
    suffix, content = case
    with tempfile.TemporaryDirectory(dir=inputs) as tmp:
        traj = write(inputs, f"{Path(tmp).name}{suffix}", content)
        try:
            code, out, err = run(["check", "--limits", str(inputs / "limits.json"), "--waypoints",
                                  str(inputs / "W.csv"), str(traj)], tmp)
        finally:
            traj.unlink()
        if code != 2:
            assert "certified" in out or "violates_limits" in out or "misses_waypoints" in out \
                or "inconsistent_knots" in out, out


def test_check_complex_trajectory(inputs):
    """The failure found (fixed): a complex array in a trajectory npz was read with its imaginary part dropped."""
    with tempfile.TemporaryDirectory(dir=inputs) as tmp:
        traj = write(inputs, "complex_traj.npz", complex_trajectory_npz())
        code, out, err = run(["check", "--limits", str(inputs / "limits.json"), "--waypoints", str(inputs / "W.csv"),
                              str(traj)], tmp)
        assert code == 2 and "imaginary" in err, err


def argv_tokens():
    return st.sampled_from(
        ["plan", "batch", "check", "--robot", "ur5", "panda", "nosuchbot", "--limits", "--waypoints", "--paths", "--out",
         "out.npz", "out.csv", "out.json", "out.xml", "sub/out.npz", "", ".", "--rate", "--format", "npz", "csv", "json",
         "xml", "--intervals-per-segment", "--chunk-size", "--quiet", "--help", "-h", "0", "-1", "1", "2", "1e3", "1e-300",
         "1e308", "nan", "inf", "99999999999999999999999", "1" * 5000, "--warm-start", "a\nb", "\x00", "é", "-"]
        + INPUTS) | st.text(max_size=8)


@FAST
@given(data=st.data())
def test_command_line(inputs, data):
    """Random command lines (no demo, no --ray, no --plot: they have their own tests)."""
    argv = data.draw(st.lists(argv_tokens(), max_size=12))
    if argv and argv[0] not in ("plan", "batch", "check") and data.draw(st.booleans()):
        argv = [data.draw(st.sampled_from(["plan", "batch", "check"]))] + argv
    if "demo" in argv[:1]:
        return
    with tempfile.TemporaryDirectory(dir=inputs) as tmp:
        for name in INPUTS:  # inside the watched folder: an --out that names an input counts as written
            (Path(tmp) / name).write_bytes((inputs / name).read_bytes())
        code, out, err = run(argv, tmp)
        assert "Traceback" not in err
        if code == 1:  # check: a trajectory that is not certified
            assert argv[0] == "check" or "certified" in out, (argv, out, err)


# the failures found (fixed): a newline in an argument (two lines on stderr), a huge --intervals-per-segment
# (OverflowError), a huge --rate (OverflowError at 1e308; at 1e9, memory exhausted: the process was killed)
@pytest.mark.parametrize("extra, needle", [
    (["a\nb"], "unrecognized arguments: a b"),
    (["--intervals-per-segment", "99999999999999999999999"], "at most 1000"),
    (["--out", "out.json", "--rate", "1e308"], "at most 1e+06"),
    (["--out", "out.csv", "--rate", "1.5e6"], "at most 1e+06"),  # 1e9 once exhausted memory
])
def test_command_line_found_failures(inputs, extra, needle):
    with tempfile.TemporaryDirectory(dir=inputs) as tmp:
        code, out, err = run(plan_argv(inputs) + extra, tmp)
        assert code == 2 and needle in err, err


def test_export_sample_count_is_bounded(inputs, monkeypatch):
    """At most cli.MAX_SAMPLES samples in a csv/json export: one line, exit 2, nothing written."""
    from totgc_jax import cli

    monkeypatch.setattr(cli, "MAX_SAMPLES", 100)
    with tempfile.TemporaryDirectory(dir=inputs) as tmp:  # the stub's T is 2 s: 200 samples at 100 Hz
        code, out, err = run(plan_argv(inputs, out="out.json"), tmp)
        assert code == 2 and "more than 100" in err, err


EXTREME = st.sampled_from([1e-300, 1e-12, 1e-6, 1e-3, 1e3, 1e6, 1e12, 1e300])


@settings(max_examples=8, deadline=None, suppress_health_check=QUIET, database=None)
@given(scale=EXTREME, kind=st.sampled_from(["velocity", "acceleration", "torque", "waypoints"]))
def test_real_planner_on_extreme_numbers(inputs, scale, kind):
    """Valid inputs of extreme magnitude (limits scaled, RMS with their peaks; or waypoint steps scaled): a plan
    (exit 0 or 1, written) or one line and exit 2. `batch` of 2 paths in one chunk: the compiled shape of
    tests/test_fanout.py (3 waypoints, 4 intervals per segment, 2 paths, the default RMS keys)."""
    with tempfile.TemporaryDirectory(dir=inputs) as tmp:
        d = json.loads(json.dumps(GOOD_LIMITS))
        P = np.stack([GOOD_W, GOOD_W[::-1]])
        if kind == "waypoints":
            P = P[:, :1] + (P - P[:, :1]) * min(scale, 1.0)  # tiny steps (huge ones leave the position limits)
        else:
            d[kind]["peak"] = [p * scale for p in d[kind]["peak"]]
            for k in d[kind].get("rms", {}):
                d[kind]["rms"][k] = [p * scale for p in d[kind]["rms"][k]]
        lim = write(inputs, f"{Path(tmp).name}.json", json.dumps(d).encode())
        paths = write(inputs, f"{Path(tmp).name}.npy", npy_bytes(P))
        try:
            code, out, err = run(["batch", "--limits", str(lim), "--paths", str(paths), "--out", "out.npz",
                                  "--intervals-per-segment", "4", "--chunk-size", "2"], tmp)
        finally:
            lim.unlink()
            paths.unlink()
        if code != 2:
            assert_planned(code, out, tmp)
