"""The command line: exit statuses, one-line errors, nothing written on bad input; plan, check,
batch, demo; export formats and figures.

Every planning call here has the same problem shape (one path of 3 waypoints, 4 intervals per
segment, whole + 2 s RMS limits), so the solver compiles once for the whole module (the notebook,
tests/test_plan.py and tests/test_payload.py load it from the persistent cache that ``main`` enables).
"""
import json
import subprocess
import sys

import numpy as np
import pytest

import totgc_jax as tg
from totgc_jax import cli
from totgc_jax.cli import main

K = "4"  # intervals per segment, shared with the notebook and tests/test_plan.py
PNG = b"\x89PNG\r\n\x1a\n"


def run_cli(*args, cwd=None):
    """Run `totgc` in a subprocess, as a user would."""
    return subprocess.run([sys.executable, "-m", "totgc_jax.cli", *args], capture_output=True, text=True, cwd=cwd)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    robot = tg.load_robot("ur5")
    limits = tg.Limits.default(robot)
    limits.to_json(d / "limits.json")
    W = np.random.default_rng(7).uniform(-1.5, 1.5, size=(3, 6))
    np.savetxt(d / "W.csv", W, delimiter=",")
    return d


def _write(files, name, content):
    p = files / name
    if isinstance(content, np.ndarray):
        np.save(p, content)
    else:
        p.write_text(content)
    return str(p)


def _limits_with(files, name, edit):
    d = json.loads((files / "limits.json").read_text())
    edit(d)
    p = files / name
    p.write_text(json.dumps(d))
    return str(p)


def _set(d, keys, value):
    for k in keys[:-1]:
        d = d[k]
    d[keys[-1]] = value


def _five_joints(d):
    for kind, key in (("position", "lower"), ("position", "upper"), ("velocity", "peak"), ("acceleration", "peak"),
                      ("torque", "peak")):
        d[kind][key].pop()
    del d["velocity"]["rms"], d["torque"]["rms"]


def _weak_joint(d):
    d["torque"]["peak"][1] = 5.0  # below the shoulder's gravity torque
    del d["torque"]["rms"]


# (case, extra args for `plan` given the files folder, text the one error line must contain)
BAD_PLAN = [
    ("missing waypoints file", lambda f: ["--waypoints", str(f / "nope.csv")], "not found"),
    ("unreadable waypoints", lambda f: ["--waypoints", _write(f, "text.csv", "a,b,c\n")], "cannot read"),
    ("ragged csv", lambda f: ["--waypoints", _write(f, "ragged.csv", "0,0,0,0,0,0\n0,0,0\n")], "cannot read"),
    ("binary garbage npy", lambda f: ["--waypoints", _write(f, "junk.npy", "not numpy")], "cannot read"),
    ("3-d array for one path", lambda f: ["--waypoints", _write(f, "w3.npy", np.zeros((2, 3, 6)))], "shape"),
    ("joint count", lambda f: ["--waypoints", _write(f, "n5.csv", "0,0,0,0,0\n1,1,1,1,1\n")], "5 joints"),
    ("NaN", lambda f: ["--waypoints", _write(f, "nan.csv", "0,0,0,0,0,0\nnan,0,0,0,0,0\n")], "NaN or inf"),
    ("inf", lambda f: ["--waypoints", _write(f, "inf.npy", np.array([[0.0] * 6, [0, 0, np.inf, 0, 0, 0]]))],
     "NaN or inf at waypoint 1, joint 2"),
    ("one waypoint", lambda f: ["--waypoints", _write(f, "one.csv", "0,0,0,0,0,0\n")], "at least 2"),
    ("empty file", lambda f: ["--waypoints", _write(f, "empty.csv", "")], "empty path"),
    ("outside position limits", lambda f: ["--waypoints", _write(f, "out.csv", "0,0,0,0,0,0\n0,0,4,0,0,0\n")],
     "waypoint 1"),
    ("unknown robot", lambda f: ["--robot", "nosuchbot"], "unknown robot"),
    ("missing limits file", lambda f: ["--limits", str(f / "missing.json")], "missing.json"),
    ("limits not JSON", lambda f: ["--limits", _write(f, "bad.json", "{")], "not valid JSON"),
    ("negative peak", lambda f: ["--limits", _limits_with(f, "neg.json", lambda d: _set(d, ["torque", "peak", 0], -1.0))],
     "torque peak"),
    ("RMS above peak", lambda f: ["--limits", _limits_with(
        f, "rms.json", lambda d: _set(d, ["velocity", "rms", "whole", 1], 99.0))], "exceeds the velocity peak"),
    ("NaN limit", lambda f: ["--limits", _limits_with(
        f, "nanlim.json", lambda d: _set(d, ["acceleration", "peak", 2], float("nan")))], "finite"),
    ("limits for 5 joints", lambda f: ["--limits", _limits_with(f, "five.json", _five_joints)], "5 joints"),
    ("cannot rest (torque peak below gravity)", lambda f: ["--limits", _limits_with(f, "weak.json", _weak_joint)],
     "cannot rest"),
    ("missing payload file", lambda f: ["--payload", str(f / "nope_payload.json")], "payload file not found"),
    ("negative payload mass", lambda f: ["--payload", _write(f, "neg_payload.json", '{"mass": -1, "segments": [1]}')],
     "mass must be a finite number >= 0"),
    ("NaN payload mass", lambda f: ["--payload", _write(f, "nan_payload.json", '{"mass": NaN, "segments": [1]}')],
     "mass must be a finite number >= 0"),
    ("payload on a missing segment", lambda f: ["--payload", _write(f, "seg_payload.json",
                                                                    '{"mass": 1, "segments": [3]}')],
     "segment 3 does not exist"),
    ("payload frame unknown", lambda f: ["--payload", _write(f, "frame_payload.json",
                                                             '{"mass": 1, "frame": "flange", "segments": [1]}')],
     "unknown frame 'flange'"),
    ("payload too heavy to hold at rest", lambda f: ["--payload", _write(f, "heavy_payload.json",
                                                                         '{"mass": 80, "segments": [1]}')],
     "cannot rest at the start pose (with its payload)"),
    ("tool speed frame unknown", lambda f: ["--limits", _limits_with(
        f, "tool_frame.json", lambda d: _set(d, ["tool_speed"], {"peak": 0.5, "frame": "flange"}))], "'flange'"),
    ("tool speed count", lambda f: ["--limits", _limits_with(
        f, "tool_count.json", lambda d: _set(d, ["tool_speed"], {"peak": [0.5, 0.5, 0.5]}))],
     "3 values but the path has 2 segments"),
    ("output folder missing", lambda f: ["--out", str(f / "no" / "such" / "t.npz")], "does not exist"),
    ("bad rate", lambda f: ["--rate", "-5"], "--rate"),
    ("bad format", lambda f: ["--format", "xml"], "--format"),
    ("bad intervals", lambda f: ["--intervals-per-segment", "0"], "at least 1"),
]


@pytest.mark.parametrize("case, make, needle", BAD_PLAN, ids=[c[0] for c in BAD_PLAN])
def test_bad_plan_input_exits_2(files, capsys, case, make, needle):
    out = files / f"out_{case.replace(' ', '_')}.npz"
    args = ["plan", "--robot", "ur5", "--limits", str(files / "limits.json"), "--waypoints", str(files / "W.csv"),
            "--out", str(out), "--plot", str(files / "never.png")] + make(files)
    before = set(files.iterdir())
    code = main(args)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err, err
    assert set(files.iterdir()) == before  # nothing written (the inputs made by `make` existed before)


def test_bad_input_in_a_subprocess(files):
    """The installed entry point: exit 2, one line on stderr, no traceback."""
    r = run_cli("plan", "--waypoints", str(files / "nope.csv"), "--out", str(files / "x.npz"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "not found" in r.stderr and "Traceback" not in r.stderr
    r = run_cli("plan", "--waypoints", str(files / "W.csv"))  # argparse: --out missing
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--out" in r.stderr


@pytest.fixture(scope="module")
def planned(files):
    """`totgc plan` to npz with a figure (the one compilation of this module)."""
    out, fig = files / "traj.npz", files / "plan.png"
    code = main(["plan", "--robot", "ur5", "--limits", str(files / "limits.json"), "--waypoints", str(files / "W.csv"),
                 "--out", str(out), "--intervals-per-segment", K, "--plot", str(fig)])
    return code, out, fig


def test_plan_then_check(files, planned, capsys):
    code, out, fig = planned
    assert code == 0 and out.exists() and fig.read_bytes()[:8] == PNG
    code = main(["check", "--robot", "ur5", "--limits", str(files / "limits.json"), "--waypoints", str(files / "W.csv"),
                 str(out), "--plot", str(files / "check.png")])
    assert code == 0 and "certified" in capsys.readouterr().out
    assert (files / "check.png").read_bytes()[:8] == PNG
    # the same trajectory against halved peaks is not certified: exit 1
    robot = tg.load_robot("ur5")
    tight = tg.Limits.default(robot).peak_only().scaled_peaks(0.5)
    tight.to_json(files / "tight.json")
    code = main(["check", "--robot", "ur5", "--limits", str(files / "tight.json"), "--waypoints", str(files / "W.csv"),
                 str(out)])
    assert code == 1
    assert "violates_limits" in capsys.readouterr().out


def test_plan_exports_ros_json_and_csv(files, planned, capsys):
    _, npz, _ = planned
    for fmt, name in (("json", "traj.json"), ("csv", "traj.dat")):
        out = files / name
        code = main(["plan", "--robot", "ur5", "--limits", str(files / "limits.json"), "--waypoints",
                     str(files / "W.csv"), "--out", str(out), "--intervals-per-segment", K, "--format", fmt,
                     "--rate", "50"])
        assert code == 0 and "sampled at 50 Hz" in capsys.readouterr().out
    ref = tg.Trajectory.load(npz)
    d = json.loads((files / "traj.json").read_text())
    assert d["joint_names"] == list(ref.joint_names)
    last = d["points"][-1]
    assert set(last) == {"positions", "velocities", "accelerations", "effort", "time_from_start"}
    assert abs(last["time_from_start"]["sec"] + 1e-9 * last["time_from_start"]["nanosec"] - ref.T) < 1e-9
    assert len(d["points"]) == len(ref.sample(tg.load_robot("ur5"), 50.0).t)
    np.testing.assert_allclose(d["points"][-1]["positions"], ref.q[-1], atol=1e-12)
    # same planner, same input: the exports load back to the npz's trajectory
    assert tg.Trajectory.load(files / "traj.json") == ref
    rows = np.loadtxt(files / "traj.dat", delimiter=",")
    assert rows.shape == (len(d["points"]), 1 + 4 * 6)
    np.testing.assert_allclose(rows[:, 1:7], [p["positions"] for p in d["points"]], atol=1e-9)


def test_check_bad_trajectory_exits_2(files, planned, capsys):
    _, npz, _ = planned
    traj = tg.Trajectory.load(npz)
    bad = {
        "missing": (files / "gone.npz", None, "not found"),
        "not a trajectory": (files / "garbage.npz", b"garbage", "cannot read"),
        "NaN": (files / "nan_traj.npz", "nan", "NaN or inf"),
        "waypoint count": (files / "wp.npz", "wp", "passes 3 waypoints"),
    }
    for case, (path, how, needle) in bad.items():
        if how == b"garbage":
            path.write_bytes(how)
        elif how == "nan":
            q = traj.q.copy()
            q[1, 2] = np.nan
            tg.Trajectory(traj.t, q, traj.qd, traj.qdd, traj.tau, traj.waypoint_index, traj.joint_names).save(path)
        waypoints = files / "W.csv"
        if how == "wp":
            path = npz
            waypoints = files / "W4.csv"
            np.savetxt(waypoints, np.vstack([np.loadtxt(files / "W.csv", delimiter=","), np.zeros((1, 6))]), delimiter=",")
        code = main(["check", "--limits", str(files / "limits.json"), "--waypoints", str(waypoints), str(path),
                     "--plot", str(files / "no_plot.png")])
        err = capsys.readouterr().err
        assert code == 2 and len(err.strip().splitlines()) == 1 and needle in err, (case, err)
        assert not (files / "no_plot.png").exists()


def test_repeated_waypoint_is_a_stop(files, capsys):
    """[A, B, B]: the robot reaches B, stays there (a zero-length segment), ends at rest; certified."""
    W = np.loadtxt(files / "W.csv", delimiter=",")
    W[2] = W[1]
    np.savetxt(files / "stop.csv", W, delimiter=",")
    out = files / "stop.npz"
    code = main(["plan", "--limits", str(files / "limits.json"), "--waypoints", str(files / "stop.csv"),
                 "--out", str(out), "--intervals-per-segment", K])
    assert code == 0, capsys.readouterr()
    traj = tg.Trajectory.load(out)
    i, j = traj.waypoint_index[1:]
    np.testing.assert_allclose(traj.q[i:j + 1], np.broadcast_to(W[1], (j - i + 1, 6)), atol=1e-6)


def test_batch_in_chunks_with_progress_and_plot(files, capsys, monkeypatch):
    rng = np.random.default_rng(11)
    P = rng.uniform(-1.5, 1.5, size=(3, 3, 6))
    P[1, 1, 2] = 4.0  # outside the elbow's limits: that path alone is infeasible
    np.save(files / "P.npy", P)
    out, fig = files / "batch.npz", files / "batch.png"
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    code = main(["batch", "--limits", str(files / "limits.json"), "--paths", str(files / "P.npy"), "--out", str(out),
                 "--intervals-per-segment", K, "--chunk-size", "1", "--plot", str(fig)])
    captured = capsys.readouterr()
    assert code == 1  # one path is infeasible
    assert "3/3" in captured.err and "planning" in captured.err  # the tqdm bar, per chunk
    assert "2/3 certified" in captured.out and "path 1: infeasible" in captured.out
    with np.load(out) as data:
        assert list(data["status"]) == ["certified", "infeasible", "certified"]
        assert data["q"].shape[0] == 3 and np.isnan(data["T"][1])
    assert fig.read_bytes()[:8] == PNG


def test_batch_streams_chunks_quietly(files, capsys, monkeypatch):
    """batch hands --chunk-size to tg.plan_chunks (which pads every chunk to one compiled shape,
    tests/test_plan.py) and collects its chunks in order; --quiet: no bar."""
    from totgc_jax.planner import PathResult, PlanResult

    calls = []
    rest = tg.Trajectory([0.0, 1.0], np.zeros((2, 6)), np.zeros((2, 6)), np.zeros((1, 6)), np.zeros((1, 6)), [0, 1, 1])

    def fake_chunks(robot, limits, P, K, chunk_size, progress):
        calls.append((P.shape, chunk_size, progress))
        for a in range(0, len(P), chunk_size):
            idx = np.arange(a, min(a + chunk_size, len(P)))
            yield idx, PlanResult(tuple(PathResult(1.0 + i, "certified", rest, None) for i in idx))

    monkeypatch.setattr(tg, "plan_chunks", fake_chunks)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)
    np.save(files / "P5.npy", np.zeros((5, 3, 6)))
    code = main(["batch", "--paths", str(files / "P5.npy"), "--out", str(files / "b5.npz"), "--chunk-size", "2",
                 "--quiet"])
    assert code == 0 and calls == [((5, 3, 6), 2, False)]
    assert "planning" not in capsys.readouterr().err
    with np.load(files / "b5.npz") as data:
        np.testing.assert_allclose(data["T"], [1.0, 2.0, 3.0, 4.0, 5.0])
    for bad, needle in ((np.zeros((3, 6)), "shape"), (np.full((2, 3, 6), np.nan), "NaN")):
        np.save(files / "Pbad.npy", bad)
        assert main(["batch", "--paths", str(files / "Pbad.npy"), "--out", str(files / "never.npz")]) == 2
        assert needle in capsys.readouterr().err and not (files / "never.npz").exists()


def test_demo_pipeline(files, capsys):
    """The demo on 3 of its waypoints (a pick, a place; built-in limits; same compiled shape as above)."""
    out = files / "demo"
    W = np.loadtxt(cli.resources.files("totgc_jax") / "data" / cli.DEMO_WAYPOINTS, delimiter=",")[[0, 3, 4]]
    np.savetxt(files / "W_demo.csv", W, delimiter=",")
    code = main(["demo", "--waypoints", str(files / "W_demo.csv"), "--intervals-per-segment", K, "--out", str(out),
                 "--warm-start"])  # as tg.plan's default: the compiled solver of the tests above
    text = capsys.readouterr().out
    assert code == 0
    for needle in ("Table I", "Table II", "TOTG-C peak only", "TOPP-RA x", "actuator life", "energy, robot [J]",
                   "torque RMS whole", "compilation"):
        assert needle in text, needle
    names = {"totgc.npz", "totgc_peak_only.npz", "toppra.npz", "toppra_reduced.npz", "totgc.json", "comparison.png",
             "tables.txt"}
    assert names <= {p.name for p in out.iterdir()}
    assert (out / "comparison.png").read_bytes()[:8] == PNG
    assert "Table I" in (out / "tables.txt").read_text()
    robot = tg.load_robot("ur5")
    limits = tg.Limits.from_json(cli.resources.files("totgc_jax") / "data" / cli.DEMO_LIMITS)
    assert tg.certify(robot, limits, W, tg.Trajectory.load(out / "totgc.npz")).certified


def test_demo_with_a_payload(files, capsys):
    """`totgc demo --payload FILE`: Table III beside the paper's tables, the loaded plan certified."""
    out = files / "demo_payload"
    payload = _write(files, "payload_demo.json", PAYLOAD)
    W = np.loadtxt(cli.resources.files("totgc_jax") / "data" / cli.DEMO_WAYPOINTS, delimiter=",")[[0, 3, 4]]
    np.savetxt(files / "W_demo.csv", W, delimiter=",")
    code = main(["demo", "--waypoints", str(files / "W_demo.csv"), "--intervals-per-segment", K, "--out", str(out),
                 "--warm-start", "--payload", payload])
    text = capsys.readouterr().out
    assert code == 0 and "Table I" in text and "Table III" in text
    table = text[text.index("Table III"):].splitlines()
    carrying = [line for line in table if line.startswith("TOTG-C planned carrying")]
    assert carrying and carrying[0].rstrip().endswith("yes")
    assert (out / "totgc_payload.npz").exists()
    assert main(["demo", "--waypoints", str(files / "W_demo.csv"), "--out", str(out),
                 "--payload", str(files / "nope.json")]) == 2


# with an inertia, as tests/test_payload.py's box: the same compiled solver
PAYLOAD = '{"mass": 3.0, "com": [0.0, 0.0, 0.1], "inertia": [[0.02, 0, 0], [0, 0.03, 0], [0, 0, 0.01]], "segments": [2]}'


def test_plan_and_check_with_a_payload(files, capsys):
    """`--payload`: the trajectory file records it, `check` uses it, or the one stated instead."""
    payload = _write(files, "payload.json", PAYLOAD)
    out = files / "carry.npz"
    common = ["--robot", "ur5", "--limits", str(files / "limits.json"), "--waypoints", str(files / "W.csv")]
    assert main(["plan", *common, "--out", str(out), "--intervals-per-segment", K, "--payload", payload]) == 0
    capsys.readouterr()
    traj = tg.Trajectory.load(out)
    assert traj.payload[0] is None and float(traj.payload[1].mass) == 3.0
    assert main(["check", *common, str(out)]) == 0
    assert "certified" in capsys.readouterr().out
    # a stated payload replaces the recorded one: 12 kg cannot even be held at the end pose
    heavy = _write(files, "heavier.json", PAYLOAD.replace("3.0", "12.0"))
    assert main(["check", *common, str(out), "--payload", heavy]) == 2
    assert "cannot rest at the end pose (with its payload)" in capsys.readouterr().err
