"""examples/trajectory_eval.py (ATE / RPE of TUM trajectories) against an independent numpy
computation: the files read by numpy.loadtxt, quaternions turned into matrices by scipy's
Rotation, the alignment by a closed-form numpy Umeyama (SVD with the reflection fix, with and
without scale), the association by the exhaustive closest-pairs-first rule of TUM's
associate.py, ATE and RPE with numpy matrix inverses and scipy's rotation magnitude."""
from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

Rotation = pytest.importorskip("scipy.spatial.transform").Rotation

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("torchlie_example_trajectory_eval",
                                               ROOT / "examples" / "trajectory_eval.py")
te = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(te)

TOL = 1e-9


# ---------------------------------------------------------------------------------- numpy reference
def np_associate(a, b, max_diff):
    """Every pair with |a_i - b_j| < max_diff, closest first, each timestamp used once."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    d = np.abs(a[:, None] - b[None, :])
    ii, jj = np.nonzero(d < max_diff)
    order = np.lexsort((jj, ii, d[ii, jj]))
    used_a, used_b, pairs = set(), set(), []
    for k in order:
        i, j = int(ii[k]), int(jj[k])
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    pairs.sort()
    return np.array([i for i, _ in pairs], dtype=np.int64), np.array([j for _, j in pairs], dtype=np.int64)


def np_umeyama(src, dst, with_scale):
    """(s, R, t) minimising sum |s R src_i + t - dst_i|^2 (Umeyama 1991), det R = +1."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / src.shape[0]
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    s = np.trace(np.diag(D) @ S) / (xs ** 2).sum(1).mean() if with_scale else 1.0
    return s, R, mu_d - s * R @ mu_s


def np_poses(rows):
    """(N, 4, 4) matrices of (tx, ty, tz, qx, qy, qz, qw) rows."""
    T = np.tile(np.eye(4), (rows.shape[0], 1, 1))
    T[:, :3, :3] = Rotation.from_quat(rows[:, 3:]).as_matrix()
    T[:, :3, 3] = rows[:, :3]
    return T


def np_evaluate(gt_file, est_file, method, max_diff, delta):
    gt = np.loadtxt(gt_file, comments="#")
    est = np.loadtxt(est_file, comments="#")
    gt, est = gt[np.argsort(gt[:, 0], kind="stable")], est[np.argsort(est[:, 0], kind="stable")]
    ig, ie = np_associate(gt[:, 0], est[:, 0], max_diff)
    Q, P = np_poses(gt[ig, 1:]), np_poses(est[ie, 1:])
    if method == "none":
        s, R, t = 1.0, np.eye(3), np.zeros(3)
    else:
        s, R, t = np_umeyama(P[:, :3, 3], Q[:, :3, 3], with_scale=method == "sim3")
    Pa = P.copy()
    Pa[:, :3, :3] = R @ P[:, :3, :3]
    Pa[:, :3, 3] = s * P[:, :3, 3] @ R.T + t
    e = np.linalg.norm(Pa[:, :3, 3] - Q[:, :3, 3], axis=1)
    E = np.linalg.inv(np.linalg.inv(Q[:-delta]) @ Q[delta:]) @ (np.linalg.inv(Pa[:-delta]) @ Pa[delta:])
    e_t = np.linalg.norm(E[:, :3, 3], axis=1)
    e_r = Rotation.from_matrix(E[:, :3, :3]).magnitude()
    return {"matched": len(ig), "scale": s, "rotation": R, "translation": t,
            "ate": {"rmse": np.sqrt(np.mean(e ** 2)), "mean": e.mean(), "median": np.median(e), "max": e.max()},
            "rpe": {"pairs": len(e_t), "trans_rmse": np.sqrt(np.mean(e_t ** 2)),
                    "rot_rmse_deg": np.degrees(np.sqrt(np.mean(e_r ** 2)))}}


# ---------------------------------------------------------------------------------- data
def _write_pair(tmp_path, mirrored=False, **kw):
    (tg, pg), (tt, pe), offset = te.synthesize(**kw)
    if mirrored:
        # a mirrored estimate: the best orthogonal map onto the ground truth is a reflection, so
        # both alignments must take the reflection fix
        pe = pe.clone()
        pe[:, 0] = -pe[:, 0]
    gt_file, est_file = tmp_path / "gt.txt", tmp_path / "est.txt"
    te.write_tum(gt_file, tg, pg, "ground truth")
    te.write_tum(est_file, tt, pe)
    return gt_file, est_file, offset


@pytest.mark.parametrize("mirrored", [False, True], ids=["plain", "mirrored"])
@pytest.mark.parametrize("delta", [1, 7])
@pytest.mark.parametrize("method", ["se3", "sim3", "none"])
def test_evaluate_matches_numpy(tmp_path, method, delta, mirrored):
    # delta 1: no dropped frames, an even number of pairs (the median of the two middle values);
    # delta 7: 241 frames less the dropped ones
    drop = 0.0 if delta == 1 else 0.05
    gt_file, est_file, _ = _write_pair(tmp_path, mirrored, n=240 if delta == 1 else 241, drop=drop, seed=delta)
    tg, pg = te.read_tum(gt_file)
    tt, pe = te.read_tum(est_file)
    ours = te.evaluate(tg, pg, tt, pe, method, max_diff=0.02, delta=delta)
    ref = np_evaluate(gt_file, est_file, method, 0.02, delta)
    assert ours["matched"] == ref["matched"] and ours["rpe"]["pairs"] == ref["rpe"]["pairs"]
    assert ours["rpe"]["delta"] == delta
    if delta == 1:
        assert ours["matched"] == 240
    assert abs(ours["scale"] - ref["scale"]) < TOL
    assert np.abs(np.array(ours["rotation"]) - ref["rotation"]).max() < TOL
    assert np.abs(np.array(ours["translation"]) - ref["translation"]).max() < TOL
    for k in ("rmse", "mean", "median", "max"):
        assert abs(ours["ate"][k] - ref["ate"][k]) < TOL, k
    for k in ("trans_rmse", "rot_rmse_deg"):
        assert abs(ours["rpe"][k] - ref["rpe"][k]) < TOL, k
    if mirrored and method != "none":
        assert np.linalg.det(np.array(ours["rotation"])) > 0


def test_zero_noise_sim3_recovers_the_known_similarity():
    (tg, pg), (tt, pe), (s, R, t) = te.synthesize(n=300, noise_t=0.0, noise_r_deg=0.0, jitter=0.0, drop=0.1,
                                                  seed=3)
    assert tt.numel() < tg.numel()                    # frames were dropped
    r = te.evaluate(tg, pg, tt, pe, "sim3")
    assert r["matched"] == tt.numel()
    assert r["ate"]["max"] < 1e-9
    assert abs(r["scale"] - s) < 1e-10 and abs(s - 1) > 0.1
    assert (torch.tensor(r["rotation"], dtype=torch.float64) - R).abs().max() < 1e-10
    assert (torch.tensor(r["translation"], dtype=torch.float64) - t).abs().max() < 1e-10
    assert r["rpe"]["trans_rmse"] < 1e-9 and r["rpe"]["rot_rmse_deg"] < 1e-7
    # a rigid alignment cannot absorb the scale
    assert te.evaluate(tg, pg, tt, pe, "se3")["ate"]["rmse"] > 0.1


def test_rpe_is_unchanged_by_a_rigid_alignment():
    (tg, pg), (tt, pe), _ = te.synthesize(n=200, seed=5)
    a, b = te.evaluate(tg, pg, tt, pe, "se3", delta=3), te.evaluate(tg, pg, tt, pe, "none", delta=3)
    assert abs(a["rpe"]["trans_rmse"] - b["rpe"]["trans_rmse"]) < 1e-12
    assert abs(a["rpe"]["rot_rmse_deg"] - b["rpe"]["rot_rmse_deg"]) < 1e-10
    assert a["ate"]["rmse"] < b["ate"]["rmse"]


def test_associate_jitter_and_missing_frames():
    gen = np.random.default_rng(0)
    gt = 100.0 + np.arange(50) / 30.0
    keep = np.setdiff1d(np.arange(50), [3, 4, 17, 40])          # frames missing from the estimate
    est = gt[keep] + gen.uniform(-0.005, 0.005, keep.size)       # jitter well inside max_diff
    est = np.concatenate((est, [gt[20] + 0.003, gt[-1] + 1.0]))  # a second candidate for frame 20; one unmatched
    ia, ib = te.associate(torch.from_numpy(gt), torch.from_numpy(est), max_diff=0.02)
    pairs = dict(zip(ia.tolist(), ib.tolist()))
    assert sorted(pairs) == keep.tolist()                        # one pair per kept frame, none for the missing
    for i, j in pairs.items():
        if i != 20:
            assert j == int(np.nonzero(keep == i)[0][0])
    # frame 20 takes the closer of its two candidates
    k20 = int(np.nonzero(keep == 20)[0][0])
    assert pairs[20] == (k20 if abs(est[k20] - gt[20]) < 0.003 else keep.size)
    assert ia.tolist() == sorted(ia.tolist()) and len(set(ib.tolist())) == ib.numel()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_associate_matches_the_exhaustive_rule(seed):
    # dense, irregular timestamps: many pairs compete for the same frames
    gen = np.random.default_rng(seed)
    a = np.sort(gen.uniform(0, 5, 120))
    b = gen.uniform(0, 5, 100)
    for max_diff in (0.01, 0.05, 0.2):
        ia, ib = te.associate(torch.from_numpy(a), torch.from_numpy(b), max_diff)
        ra, rb = np_associate(a, b, max_diff)
        assert ia.tolist() == ra.tolist() and ib.tolist() == rb.tolist()
        assert np.all(np.abs(a[ra] - b[rb]) < max_diff)


def test_read_tum_comments_separators_and_errors(tmp_path):
    f = tmp_path / "traj.txt"
    f.write_text("# ground truth\n# timestamp tx ty tz qx qy qz qw\n\n"
                 "2.0 1 2 3 0 0 0 1\n"
                 "1.5,0.5,0,0,0,0,0.7071067811865476,0.7071067811865476\n"
                 "  1.0\t0 0 0 0 0 0 1\n", encoding="utf-8")
    stamps, poses = te.read_tum(f)
    assert stamps.tolist() == [1.0, 1.5, 2.0]                    # sorted by timestamp
    assert poses.shape == (3, 7) and poses.dtype == torch.float64
    assert poses[2].tolist() == [1, 2, 3, 0, 0, 0, 1]
    X = te.SE3.from_vec7(poses[1])
    R_sp = Rotation.from_quat([0, 0, math.sqrt(0.5), math.sqrt(0.5)]).as_matrix()
    assert np.abs(X[:3, :3].numpy() - R_sp).max() < 1e-15
    bad = tmp_path / "bad.txt"
    bad.write_text("1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n", encoding="utf-8")
    with pytest.raises(ValueError, match=r"bad.txt:2: expected 8 fields"):
        te.read_tum(bad)


def test_write_read_round_trip(tmp_path):
    (tg, pg), _, _ = te.synthesize(n=50, seed=7)
    te.write_tum(tmp_path / "t.txt", tg, pg, "header")
    stamps, poses = te.read_tum(tmp_path / "t.txt")
    assert (stamps - tg).abs().max() < 1e-6                      # written to the microsecond
    assert torch.equal(poses, pg)                                # 17 significant digits: exact


def test_main_on_files(tmp_path, capsys):
    gt_file, est_file, (s, _, _) = _write_pair(tmp_path, n=200, seed=11)
    te.main([str(gt_file), str(est_file), "--align", "sim3", "--delta", "4", "--json"])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert list(out["results"]) == ["sim3"]
    ref = np_evaluate(gt_file, est_file, "sim3", 0.02, 4)
    assert abs(out["results"]["sim3"]["ate"]["rmse"] - ref["ate"]["rmse"]) < TOL
    assert abs(out["results"]["sim3"]["scale"] - s) < 0.01 * s
    assert "true_scale" not in out


def test_errors():
    (tg, pg), (tt, pe), _ = te.synthesize(n=40, seed=1)
    with pytest.raises(ValueError, match="alignment must be one of"):
        te.evaluate(tg, pg, tt, pe, "sim2")
    with pytest.raises(ValueError, match="delta must be in"):
        te.evaluate(tg, pg, tt, pe, "se3", delta=1000)
    with pytest.raises(ValueError, match="poses associated"):
        te.evaluate(tg, pg, tt + 10.0, pe, "se3")
