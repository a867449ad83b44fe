#!/usr/bin/env python
"""Trajectory evaluation: absolute and relative pose error of an estimated trajectory against
ground truth, from TUM-format files, with torchlie's SE3 / Sim3 alignment.

A TUM trajectory file has one pose a line, ``timestamp tx ty tz qx qy qz qw`` (the translation
and the unit quaternion, scalar last, of the camera-to-world pose), ``#`` starting a comment line;
commas and tabs separate like spaces. The steps:

* association: each estimate timestamp is paired with the nearest ground-truth timestamp within
  ``--max-diff`` seconds, one to one, closest pairs first (the rule of the TUM RGB-D benchmark's
  associate.py): frames missing from either file, and timestamps that differ by jitter, are
  handled;
* alignment of the estimated positions onto the ground-truth ones: ``torchlie.SE3.align``
  (rotation and translation, Kabsch), ``torchlie.Sim3.align`` (also the scale, Umeyama), or none;
  the aligned pose of an estimate (R, t) under the similarity p -> s R_a p + t_a is
  (R_a R, s R_a t + t_a);
* ATE: the translation error |t_est_aligned - t_gt| of every matched pose: RMSE, mean, median
  and max;
* RPE over a frame delta d (``--delta``): with Q the ground truth and P the aligned estimate,
  E_i = between(between(Q_i, Q_{i+d}), between(P_i, P_{i+d})) = (Q_i^-1 Q_{i+d})^-1 (P_i^-1 P_{i+d});
  the RMSE of |translation(E_i)| and of the rotation angle |omega| of SE3.log(E_i) (in degrees).
  A rigid alignment does not change the RPE; a Sim3 alignment scales its translations.

With no file arguments a ground-truth trajectory and an estimate are synthesised (the estimate
is the ground truth seen through a known similarity, with position and rotation noise, timestamp
jitter and dropped frames), written as TUM files to a temporary folder and evaluated.

    python examples/trajectory_eval.py                       # synthetic pair, every alignment
    python examples/trajectory_eval.py gt.txt est.txt --align sim3 --delta 10 --json
"""
from __future__ import annotations

import argparse
import bisect
import json
import math
import os
import tempfile

import torch

import torchlie

SE3, Sim3 = torchlie.SE3, torchlie.Sim3
F64 = torch.float64
ALIGNMENTS = ("se3", "sim3", "none")


# --------------------------------------------------------------------------------------
# TUM files
# --------------------------------------------------------------------------------------
def read_tum(path):
    """(timestamps (N,) float64, poses (N, 7) float64 as (tx, ty, tz, qx, qy, qz, qw)) of a TUM
    trajectory file, sorted by timestamp. Blank lines and lines starting with '#' are skipped;
    a line with other than 8 fields raises ValueError naming the file and line."""
    stamps, poses = [], []
    with open(path, encoding="utf-8") as f:
        for number, line in enumerate(f, 1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            fields = line.replace(",", " ").replace("\t", " ").split()
            if len(fields) != 8:
                raise ValueError(f"{path}:{number}: expected 8 fields (timestamp tx ty tz qx qy qz qw), "
                                 f"got {len(fields)}")
            values = [float(x) for x in fields]
            stamps.append(values[0])
            poses.append(values[1:])
    stamps = torch.tensor(stamps, dtype=F64)
    poses = torch.tensor(poses, dtype=F64).reshape(-1, 7)
    order = torch.argsort(stamps, stable=True)
    return stamps[order], poses[order]


def write_tum(path, stamps, poses, header=None):
    """Writes timestamps (N,) and (N, 7) poses (tx, ty, tz, qx, qy, qz, qw) as a TUM file."""
    with open(path, "w", encoding="utf-8") as f:
        if header:
            f.write(f"# {header}\n")
        f.write("# timestamp tx ty tz qx qy qz qw\n")
        for s, v in zip(stamps.tolist(), poses.tolist()):
            f.write(f"{s:.6f} " + " ".join(f"{x:.17g}" for x in v) + "\n")


# --------------------------------------------------------------------------------------
# Association, alignment, errors
# --------------------------------------------------------------------------------------
def associate(stamps_a, stamps_b, max_diff=0.02, offset=0.0):
    """One-to-one pairs (ia, ib) (two int64 tensors, sorted by ia) of timestamps with
    |a - (b + offset)| < max_diff: every candidate pair is considered, closest first, and a pair
    is kept when neither of its timestamps is already taken (TUM's associate.py)."""
    a = [float(x) for x in stamps_a]
    b = sorted((float(x) + offset, j) for j, x in enumerate(stamps_b))
    b_times = [t for t, _ in b]
    candidates = []
    for i, ta in enumerate(a):
        lo = bisect.bisect_left(b_times, ta - max_diff)
        hi = bisect.bisect_right(b_times, ta + max_diff)
        for tb, j in b[lo:hi]:
            d = abs(ta - tb)
            if d < max_diff:
                candidates.append((d, i, j))
    candidates.sort()
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in candidates:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    pairs.sort()
    ia = torch.tensor([i for i, _ in pairs], dtype=torch.int64)
    ib = torch.tensor([j for _, j in pairs], dtype=torch.int64)
    return ia, ib


def alignment(gt_xyz, est_xyz, method):
    """(s, R, t) of the similarity p -> s R p + t taking the estimated positions (P, 3) onto the
    ground-truth ones: SE3.align (s = 1), Sim3.align, or the identity for "none"."""
    if method == "se3":
        R, t = SE3.to_rt(SE3.align(est_xyz, gt_xyz))
        return torch.ones((), dtype=F64), R, t
    if method == "sim3":
        return Sim3.to_srt(Sim3.align(est_xyz, gt_xyz))
    if method == "none":
        return torch.ones((), dtype=F64), torch.eye(3, dtype=F64), torch.zeros(3, dtype=F64)
    raise ValueError(f"alignment must be one of {ALIGNMENTS}, got {method!r}")


def apply_alignment(s, R_a, t_a, poses):
    """SE3 poses (N, 4, 4) of the estimate after the similarity: (R_a R, s R_a t + t_a)."""
    R, t = SE3.to_rt(poses)
    return SE3.from_rt(R_a @ R, s * t @ R_a.T + t_a)


def _median(e):
    """The median (the mean of the two middle values for an even count)."""
    v, n = e.sort().values, e.numel()
    return float(v[n // 2]) if n % 2 else float(v[n // 2 - 1: n // 2 + 1].mean())


def _stats(e):
    return {"rmse": float(e.square().mean().sqrt()), "mean": float(e.mean()), "median": _median(e),
            "max": float(e.max())}


def ate(gt, est):
    """Translation errors |t_est - t_gt| (N,) of matched SE3 poses (N, 4, 4)."""
    return (SE3.to_rt(est)[1] - SE3.to_rt(gt)[1]).norm(dim=-1)


def rpe(gt, est, delta=1):
    """(translation errors (M,), rotation angles in radians (M,)) of the relative pose errors
    E_i = between(between(Q_i, Q_{i+d}), between(P_i, P_{i+d})), i = 0 ... N - d - 1."""
    if not 1 <= delta < gt.shape[0]:
        raise ValueError(f"delta must be in [1, {gt.shape[0] - 1}] for {gt.shape[0]} matched poses, got {delta}")
    rel_gt = SE3.between(gt[:-delta], gt[delta:])
    rel_est = SE3.between(est[:-delta], est[delta:])
    E = SE3.between(rel_gt, rel_est)
    return SE3.to_rt(E)[1].norm(dim=-1), SE3.log(E)[..., 3:].norm(dim=-1)


def evaluate(gt_stamps, gt_poses, est_stamps, est_poses, method="sim3", max_diff=0.02, delta=1):
    """ATE and RPE of an estimated trajectory against ground truth (timestamps (N,), poses (N, 7)
    as in read_tum) after association and the alignment `method` ("se3", "sim3" or "none").

    Returns a dict: matched (number of associated poses), scale, rotation (3x3 list),
    translation (the alignment p -> s R p + t), ate {rmse, mean, median, max} (same length unit
    as the files), rpe {delta, pairs, trans_rmse, rot_rmse_deg}."""
    ig, ie = associate(gt_stamps, est_stamps, max_diff)
    if ig.numel() < 3:
        raise ValueError(f"only {ig.numel()} poses associated within {max_diff} s: at least 3 are needed")
    gt = SE3.from_vec7(gt_poses[ig])
    est = SE3.from_vec7(est_poses[ie])
    s, R_a, t_a = alignment(SE3.to_rt(gt)[1], SE3.to_rt(est)[1], method)
    est_aligned = apply_alignment(s, R_a, t_a, est)
    e_t, e_r = rpe(gt, est_aligned, delta)
    return {"alignment": method, "matched": int(ig.numel()), "scale": float(s),
            "rotation": R_a.tolist(), "translation": t_a.tolist(),
            "ate": _stats(ate(gt, est_aligned)),
            "rpe": {"delta": delta, "pairs": int(e_t.numel()), "trans_rmse": float(e_t.square().mean().sqrt()),
                    "rot_rmse_deg": math.degrees(float(e_r.square().mean().sqrt()))}}


# --------------------------------------------------------------------------------------
# Synthetic trajectories
# --------------------------------------------------------------------------------------
def ground_truth_at(times):
    """A smooth camera trajectory (N, 4, 4) at the given times (s): a loop of about 4 m with
    height and heading changes."""
    w = 2 * math.pi / 20.0
    pos = torch.stack((2.0 * torch.sin(w * times), 1.5 * torch.sin(2 * w * times), 0.3 * torch.sin(3 * w * times)), -1)
    rot = torch.stack((0.2 * torch.sin(w * times), 0.1 * torch.cos(2 * w * times), w * times), -1)
    return SE3.from_rt(torchlie.SO3.exp(rot), pos)


def synthesize(n=600, rate=30.0, scale=0.6, noise_t=0.01, noise_r_deg=0.3, jitter=0.004, drop=0.05,
               seed=0):
    """A ground-truth trajectory of n poses at `rate` Hz and an estimate of it, both as
    (timestamps (N,), poses (N, 7)), and the similarity (s, R, t), s = `scale`, that maps the
    estimate's frame onto the ground truth's: an estimated pose is (R^T R_gt, R^T (t_gt - t) / s),
    so that s R t_est + t = t_gt, with the ground truth taken at the estimate's own timestamps, plus
    Gaussian position noise (std noise_t), rotation noise (std noise_r_deg degrees per axis),
    timestamp jitter (std `jitter` s) and a fraction `drop` of the frames removed."""
    gen = torch.Generator().manual_seed(seed)
    t_gt = torch.arange(n, dtype=F64) / rate + 1.0e9          # Unix-epoch-like timestamps
    X_gt = ground_truth_at(t_gt - t_gt[0])
    keep = torch.rand(n, generator=gen, dtype=F64) >= drop
    t_est = t_gt[keep] + jitter * torch.randn(int(keep.sum()), generator=gen, dtype=F64)
    X_true = ground_truth_at(t_est - t_gt[0])
    R_off = torchlie.SO3.exp(torch.tensor([0.3, -0.5, 1.1], dtype=F64))
    t_off = torch.tensor([1.0, -2.0, 0.5], dtype=F64)
    R, t = SE3.to_rt(X_true)
    m = t.shape[0]
    R_est = R_off.T @ R
    if noise_r_deg:
        R_est = R_est @ torchlie.SO3.exp(math.radians(noise_r_deg) * torch.randn(m, 3, generator=gen, dtype=F64))
    t_est_xyz = (t - t_off) @ R_off / scale + noise_t * torch.randn(m, 3, generator=gen, dtype=F64)
    est = SE3.to_vec7(SE3.from_rt(R_est, t_est_xyz))
    return (t_gt, SE3.to_vec7(X_gt)), (t_est, est), (scale, R_off, t_off)


# --------------------------------------------------------------------------------------
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("groundtruth", nargs="?", help="TUM file of the ground truth (omit both files: synthetic data)")
    ap.add_argument("estimate", nargs="?", help="TUM file of the estimate")
    ap.add_argument("--align", choices=ALIGNMENTS + ("all",), default="all", help="alignment (default: all three)")
    ap.add_argument("--max-diff", type=float, default=0.02, help="largest timestamp difference of a pair (s)")
    ap.add_argument("--delta", type=int, default=1, help="RPE frame delta")
    ap.add_argument("--seed", type=int, default=0, help="synthetic data: random seed")
    ap.add_argument("--frames", type=int, default=600, help="synthetic data: ground-truth poses")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = ap.parse_args(argv)
    if (args.groundtruth is None) != (args.estimate is None):
        ap.error("give both files (ground truth and estimate) or neither")
    methods = ALIGNMENTS if args.align == "all" else (args.align,)
    synthetic = None
    with tempfile.TemporaryDirectory() as tmp:
        if args.groundtruth is None:
            (tg, pg), (te, pe), (s, _, _) = synthesize(n=args.frames, seed=args.seed)
            gt_path, est_path = os.path.join(tmp, "groundtruth.txt"), os.path.join(tmp, "estimate.txt")
            write_tum(gt_path, tg, pg, "synthetic ground truth")
            write_tum(est_path, te, pe, f"synthetic estimate: the ground truth through a similarity of scale {s}")
            synthetic = {"true_scale": s}
        else:
            gt_path, est_path = args.groundtruth, args.estimate
        gt_stamps, gt_poses = read_tum(gt_path)
        est_stamps, est_poses = read_tum(est_path)
    results = {m: evaluate(gt_stamps, gt_poses, est_stamps, est_poses, m, args.max_diff, args.delta) for m in methods}
    first = results[methods[0]]
    print(f"# {'synthetic pair' if synthetic else gt_path + ' / ' + est_path}: {gt_stamps.numel()} ground-truth "
          f"poses, {est_stamps.numel()} estimated, {first['matched']} associated (max diff {args.max_diff} s)\n")
    print(f"| alignment | scale | ATE RMSE | ATE mean | ATE median | ATE max | RPE trans RMSE (delta {args.delta}) "
          f"| RPE rot RMSE [deg] |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for m, r in results.items():
        a = r["ate"]
        print(f"| {m} | {r['scale']:.4f} | {a['rmse']:.4f} | {a['mean']:.4f} | {a['median']:.4f} | {a['max']:.4f} "
              f"| {r['rpe']['trans_rmse']:.4f} | {r['rpe']['rot_rmse_deg']:.3f} |")
    if synthetic:
        print(f"\nthe scale of the similarity the synthetic estimate was built with: {synthetic['true_scale']:.4f}")
    if args.json:
        out = {"n_groundtruth": gt_stamps.numel(), "n_estimate": est_stamps.numel(), "results": results}
        if synthetic:
            out.update(synthetic)
        print(json.dumps(out))


if __name__ == "__main__":
    main()
