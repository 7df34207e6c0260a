"""TOTGCLayer (totgc_jax/torch.py): torch forward and backward through the JAX VJP, against finite
differences; and the example pipeline notebook, executed on a small size.

The problem shape is the one of tests/test_diff.py (UR5 with its wrist locked, 2 paths of 3
waypoints, 2 intervals per segment, float64), so in one pytest session the JAX programs compile once.
"""
import os
import re
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import jax  # noqa: E402

import totgc_jax as tg  # noqa: E402
from totgc_jax import diff  # noqa: E402
from totgc_jax.torch import TOTGCLayer  # noqa: E402

JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint")
K = 2
NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "torch_pipeline.ipynb"


@pytest.fixture(scope="module")
def arm():
    return tg.load_robot("ur5", joints=JOINTS)


@pytest.fixture(scope="module")
def limits(arm):
    return tg.Limits.default(arm, acceleration=20.0, torque_rms={"whole": 0.25, "2.0": 0.35})


@pytest.fixture(scope="module")
def paths(arm):
    return np.random.default_rng(7).uniform(-1.5, 1.5, size=(2, 3, arm.n))


@pytest.fixture(scope="module")
def layer(arm, limits):
    return TOTGCLayer(arm, limits, K)


def test_import_does_not_import_torch_layer():
    import subprocess
    import sys

    code = "import sys, totgc_jax; assert 'totgc_jax.torch' not in sys.modules and 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_forward_matches_planner(layer, arm, limits, paths):
    W = torch.tensor(paths, dtype=torch.float64)
    T = layer(W)
    assert T.shape == (2,) and T.dtype == torch.float64
    assert list(layer.last_status) == [diff.OK, diff.OK]
    ref = tg.plan(arm, limits, paths, K, options=diff.GRADIENT_OPTIONS)
    assert ref.status == ["certified", "certified"]
    np.testing.assert_allclose(T.numpy(), ref.T, rtol=1e-6)


def test_backward_gradcheck(layer, paths):
    """torch.autograd.gradcheck: the full numerical Jacobian (central differences of 2 x 18 re-solves).

    gradcheck's default tolerances (atol 1e-5, rtol 1e-3) assume an exact function; T* comes from
    an iterative solve accurate to ~1e-9 s, so the step is 1e-4 rad and the tolerances those of the
    issue: 2% relative plus 1e-4 s/rad absolute."""
    W = torch.tensor(paths, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(layer, (W,), eps=1e-4, atol=1e-4, rtol=2e-2, nondet_tol=1e-12)


def test_backward_matches_jax_and_optimiser_step(layer, arm, limits, paths):
    W = torch.tensor(paths, dtype=torch.float64, requires_grad=True)
    layer(W).sum().backward()
    with jax.enable_x64(True):
        g = jax.grad(lambda W: tg.plan(arm, limits, W, K).T.sum())(jax.numpy.asarray(paths))
    np.testing.assert_allclose(W.grad.numpy(), np.asarray(g), rtol=1e-10, atol=1e-14)


def test_trajectory_output_backward(arm, limits, paths):
    layer = TOTGCLayer(arm, limits, K, return_trajectory=True)
    W = torch.tensor(paths, dtype=torch.float64, requires_grad=True)
    T, traj = layer(W)
    assert traj.q.shape == (2, 2 * K + 1, arm.n) and traj.tau.shape == (2, 2 * K, arm.n)
    torch.testing.assert_close(traj.t[:, -1], T)
    loss = T.sum() + (traj.q**2).sum() + 1e-3 * (traj.tau**2).sum()
    loss.backward()
    with jax.enable_x64(True):
        def f(W):
            p = tg.plan(arm, limits, W, K)
            tr = p.trajectory
            return p.T.sum() + (tr.q**2).sum() + 1e-3 * (tr.tau**2).sum()

        g = jax.grad(f)(jax.numpy.asarray(paths))
    np.testing.assert_allclose(W.grad.numpy(), np.asarray(g), rtol=1e-9, atol=1e-12)
    assert np.isfinite(W.grad.numpy()).all()


def test_unconverged_path_gets_nan_gradient(arm, limits, paths):
    bad = jax.tree_util.tree_map(np.array, limits)
    bad.position_lower[0] = paths[0, :, 0].min() + 0.2
    layer = TOTGCLayer(arm, bad, K)
    W = torch.tensor(paths, dtype=torch.float64, requires_grad=True)
    layer(W).sum().backward()
    assert [diff.status_name(s) for s in layer.last_status] == ["not_converged", "ok"]
    assert torch.isnan(W.grad[0]).all() and torch.isfinite(W.grad[1]).all()


def test_no_grad_forward(layer, paths):
    with torch.no_grad():
        T = layer(torch.tensor(paths, dtype=torch.float32))
    assert T.dtype == torch.float32 and not T.requires_grad


def test_notebook_executes(tmp_path):
    """notebooks/torch_pipeline.ipynb end to end on a small size (TOTGC_NOTEBOOK_SMALL=1)."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    env_before = os.environ.get("TOTGC_NOTEBOOK_SMALL")
    os.environ["TOTGC_NOTEBOOK_SMALL"] = "1"
    os.environ.setdefault("MPLBACKEND", "Agg")
    try:
        client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                         resources={"metadata": {"path": str(tmp_path)}})
        client.execute()
    finally:
        if env_before is None:
            os.environ.pop("TOTGC_NOTEBOOK_SMALL")
        else:
            os.environ["TOTGC_NOTEBOOK_SMALL"] = env_before
    outputs = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    match = re.search(r"T\* fell from ([0-9.]+) s to ([0-9.]+) s", outputs)
    assert match, outputs[-2000:]
    assert float(match.group(2)) < 0.99 * float(match.group(1))  # every step certified, cycle time down
