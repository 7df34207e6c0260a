"""The command line: exit statuses, one-line errors, nothing written on bad input."""
import json
import subprocess
import sys

import numpy as np
import pytest

import totgc_jax as tg
from totgc_jax.cli import main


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


def _bad(files, name, content):
    p = files / name
    p.write_text(content)
    return str(p)


@pytest.mark.parametrize(
    "case, make, needle",
    [
        ("missing waypoints", lambda f: str(f / "nope.csv"), "not found"),
        ("NaN", lambda f: _bad(f, "nan.csv", "0,0,0,0,0,0\nnan,0,0,0,0,0\n"), "NaN"),
        ("joint count", lambda f: _bad(f, "n5.csv", "0,0,0,0,0\n1,1,1,1,1\n"), "joints"),
        ("one waypoint", lambda f: _bad(f, "one.csv", "0,0,0,0,0,0\n"), "at least 2"),
        ("unreadable", lambda f: _bad(f, "text.csv", "a,b,c\n"), "cannot read"),
        ("outside limits", lambda f: _bad(f, "out.csv", "0,0,0,0,0,0\n0,0,4,0,0,0\n"), "waypoint 1"),
    ],
)
def test_bad_waypoints_exit_2(files, case, make, needle):
    out = files / f"out_{case.replace(' ', '_')}.npz"
    r = run_cli("plan", "--robot", "ur5", "--limits", str(files / "limits.json"), "--waypoints", make(files), "--out", str(out))
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr
    assert not out.exists()


def test_bad_limits_and_robot_exit_2(files):
    bad = json.loads((files / "limits.json").read_text())
    bad["torque"]["peak"][0] = -1.0
    p = files / "bad_limits.json"
    p.write_text(json.dumps(bad))
    for args, needle in (
        (["--limits", str(p)], "torque"),
        (["--robot", "nosuchbot"], "unknown robot"),
        (["--limits", str(files / "missing.json")], "missing.json"),
    ):
        r = run_cli("plan", "--waypoints", str(files / "W.csv"), "--out", str(files / "x.npz"), *args)
        assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_plan_then_check(files, capsys):
    out = files / "traj.npz"
    code = main(["plan", "--robot", "ur5", "--limits", str(files / "limits.json"), "--waypoints", str(files / "W.csv"),
                 "--out", str(out), "--intervals-per-segment", "4"])
    assert code == 0 and out.exists()
    assert "certified" in capsys.readouterr().out
    code = main(["check", "--robot", "ur5", "--limits", str(files / "limits.json"), "--waypoints", str(files / "W.csv"), str(out)])
    assert code == 0
    # the same trajectory against halved torque peaks is not certified: exit 1
    robot = tg.load_robot("ur5")
    tight = tg.Limits.default(robot).peak_only().scaled_peaks(0.5)
    tight.to_json(files / "tight.json")
    code = main(["check", "--robot", "ur5", "--limits", str(files / "tight.json"), "--waypoints", str(files / "W.csv"), str(out)])
    assert code == 1
    assert "violates_limits" in capsys.readouterr().out
