"""Run the examples at small sizes and check the numbers they report, not only the exit code.

Each example is run in a subprocess with ``--json``; its last stdout line is one JSON object.
The whole module takes well under a minute on a laptop CPU.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import SLOW

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def run_example(name, *args, timeout=120):
    cmd = [sys.executable, str(EXAMPLES / name), *map(str, args), "--json"]
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", "2")
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{name} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    lines = [ln for ln in proc.stdout.strip().splitlines() if ln.strip()]
    assert lines, f"{name} printed nothing"
    return json.loads(lines[-1]), proc.stdout


def _finite(*xs):
    return all(isinstance(x, (int, float)) and math.isfinite(x) for x in xs)


@SLOW
def test_homography_parity_with_opencv():
    out, text = run_example("homography_refinement.py", "--n-problems", 256, "--repeat", 1, "--seed", 3)
    for k in ("n_problems", "rmse_torchlie", "rmse_opencv", "rmse_kornia",
              "time_torchlie_s", "time_opencv_s", "time_kornia_s"):
        assert k in out, k
    assert out["n_problems"] == 256
    assert _finite(out["rmse_torchlie"], out["rmse_opencv"], out["rmse_kornia"])
    # same objective as OpenCV's LM: parity within 1% (median and mean over problems)
    assert out["rmse_torchlie"] <= 1.01 * out["rmse_opencv"]
    assert out["rmse_torchlie_mean"] <= 1.01 * out["rmse_opencv_mean"]
    # the least-squares fit explains the noisy points better than the true H (sigma = 1 px:
    # E||noise||^2 = 2 px^2, so the ground-truth RMSE is ~sqrt(2))
    assert out["rmse_torchlie"] < out["rmse_gt"]
    assert 1.2 < out["rmse_gt"] < 1.6
    assert out["rmse_torchlie"] <= out["rmse_init"] + 1e-9
    assert out["lm_unconverged"] == 0
    assert "| torchlie LM (SL3) |" in text and "| OpenCV findHomography(0) |" in text


def test_homography_perturbed_init_converges():
    out, _ = run_example("homography_refinement.py", "--n-problems", 128, "--repeat", 1, "--init", "perturbed",
                         "--no-kornia")
    assert out["rmse_init"] > 5.0                   # really perturbed
    assert out["rmse_torchlie"] <= 1.01 * out["rmse_opencv"]
    assert out["rmse_torchlie_mean"] <= 1.01 * out["rmse_opencv_mean"]


def test_homography_outliers_robust():
    out, _ = run_example("homography_refinement.py", "--n-problems", 128, "--repeat", 1, "--outliers", 0.2,
                         "--no-kornia")
    assert out["robust"] in ("cauchy", "huber")
    # inlier RMSE at the noise level (the least-squares OpenCV fit is ruined by the outliers)
    assert out["rmse_torchlie"] < 1.05 * out["rmse_gt"]
    assert out["rmse_opencv"] > 3 * out["rmse_torchlie"]


@SLOW
def test_homography_photometric():
    out, _ = run_example("homography_refinement.py", "--n-problems", 32, "--repeat", 1, "--no-opencv",
                         "--no-kornia", "--photometric", "--n-patches", 16, "--photo-iters", 15)
    assert out["corner_err_before_px"] > 3.0
    assert out["corner_err_after_px"] < 0.5
    assert out["photo_converged_frac"] >= 0.85
    # autograd gradients through SL3.exp (warp_perspective) and SL3.act (grid_sample) agree with J^T e
    assert out["photo_grad_cos_exp_vs_analytic"] > 0.98
    assert out["photo_grad_cos_act_vs_analytic"] > 0.98
    assert out["photo_grad_cos_exp_vs_act"] > 0.999


@SLOW
def test_vo_layer_training_reduces_error():
    out, _ = run_example("vo_layer.py", "--steps", 60, "--batch", 16, "--n-test", 256, "--no-peer")
    for k in ("rot_err_deg_before", "rot_err_deg_after", "trans_err_before", "trans_err_after", "train_step_ms"):
        assert k in out and _finite(out[k]), k
    assert out["rot_err_deg_after"] < 0.3 * out["rot_err_deg_before"]
    assert out["trans_err_after"] < 0.3 * out["trans_err_before"]
    assert out["weight_inlier_mean"] > 3 * out["weight_outlier_mean"]
    assert out["train_step_ms"] > 0


@SLOW
@pytest.mark.parametrize("dtype,tol", [("float64", 1e-11), ("float32", 2e-5)])
def test_roundtrip_all_groups(dtype, tol):
    out, _ = run_example("roundtrip.py", "--batch", 20000, "--dtype", dtype, "--repeat", 1)
    groups = out["groups"]
    assert sorted(groups) == sorted(["SO2", "SE2", "Sim2", "Aff2", "SL3", "SO3", "SE3", "Sim3"])
    for name, r in groups.items():
        assert r["non_finite"] == 0, name
        assert r["max_rel_err_tangent"] < tol, (name, r)
        assert r["max_rel_err_exp_log_random"] < tol, (name, r)


def test_gradcheck_layer():
    out, text = run_example("gradcheck_layer.py", "--cameras", 2, "--points", 4, "--seed", 1)
    assert (out["cameras"], out["points"]) == (2, 4)
    # the layer is correct: the checks along SE3 pass, the plain check on the matrices does not
    assert out["gradcheck"] is True and out["gradcheck_right"] is True and out["gradgradcheck"] is True
    assert out["plain_gradcheck_on_matrix"] is False
    # its tangent Jacobian is the hand-derived d proj / d q . act_jacobian
    assert out["jacobian_max_rel_err_analytic"] < 1e-12
    assert out["jacobian_max_rel_err_numerical"] < 1e-7
    # the broken layer (transposed rotation in the points' gradient) is caught and named
    assert out["broken_layer_caught"] is True
    assert "with respect to input 1 is wrong: worst entry" in out["broken_message"]
    assert "torchlie.testing.gradcheck (poses along SE3, left):  True" in text


def test_trajectory_eval_synthetic():
    out, text = run_example("trajectory_eval.py", "--frames", 200, "--seed", 2)
    res = out["results"]
    assert sorted(res) == ["none", "se3", "sim3"]
    assert out["n_groundtruth"] == 200 and 0 < out["n_estimate"] < 200      # frames dropped from the estimate
    for r in res.values():
        assert r["matched"] == out["n_estimate"]                          # every estimate associated
        assert _finite(r["ate"]["rmse"], r["ate"]["max"], r["rpe"]["trans_rmse"], r["rpe"]["rot_rmse_deg"])
        assert r["ate"]["median"] <= r["ate"]["max"] and r["ate"]["mean"] <= r["ate"]["rmse"]
    # Sim3 recovers the scale the estimate was built with and leaves the noise: 0.01 per axis in the
    # estimate's units, times the scale, sqrt(3) axes
    assert abs(res["sim3"]["scale"] - out["true_scale"]) < 0.01 * out["true_scale"]
    noise = 0.01 * out["true_scale"] * math.sqrt(3)
    assert 0.5 * noise < res["sim3"]["ate"]["rmse"] < 2 * noise
    assert res["sim3"]["ate"]["rmse"] < res["se3"]["ate"]["rmse"] < res["none"]["ate"]["rmse"]
    assert res["se3"]["scale"] == 1.0 and res["none"]["scale"] == 1.0
    # a rigid alignment leaves the relative errors unchanged
    assert abs(res["se3"]["rpe"]["rot_rmse_deg"] - res["none"]["rpe"]["rot_rmse_deg"]) < 1e-9
    assert "| sim3 |" in text


def test_pnp_refinement_parity_with_opencv():
    out, text = run_example("pnp_refinement.py", "--n-problems", 128, "--points", 24, "--repeat", 1)
    assert out["n_problems"] == 128 and out["points"] == 24
    # both reach the least-squares minimum from the same start: the final costs agree problem by
    # problem (measured 1.1e-9 at 16 points, 3.7e-10 at 64) and are at the noise level
    assert out["cost_rel_diff_max"] < 1e-7 and out["torchlie_higher_cost"] == 0
    assert out["rmse_start_median"] > 10 * out["rmse_torchlie_median"]
    assert 0.3 < out["rmse_torchlie_median"] < 1.0  # 0.5 px noise per axis: ~0.7 px RMSE
    assert out["rot_error_deg_median"] < 0.5
    assert _finite(out["torchlie_s"], out["torchlie_1thread_s"], out["opencv_s"], out["speedup"])
    assert "| cv2.solvePnPRefineLM loop | 1 |" in text
