#!/usr/bin/env python
"""Batched PnP refinement on SE(3) with torchlie's fused projective normal equations.

Thousands of camera poses are refined at once by Levenberg-Marquardt on SE(3): per iteration one
call of ``SE3.project_normal_equations`` (the pinhole reprojection error's J^T W J, J^T W r and
cost, summed over each problem's points in one C++ pass), one batched damped 6x6 Cholesky solve
(``torchlie.solve_spd``) and one
``SE3.retract``; a step that does not lower a problem's cost is rejected for that problem and its
damping raised.

The same problems are solved by a loop of ``cv2.solvePnPRefineLM`` (OpenCV's Levenberg-Marquardt
refinement of the same reprojection error) from the same start; the script prints the
reprojection RMSE of both, how far their final costs are apart, and the time of each (best of
``--repeat`` interleaved runs): torchlie with torch's default intra-op threads and with one
thread, OpenCV's loop on one thread.

Synthetic data (no downloads): random cameras (pinhole, 640x480, f = 520) look at ``--points``
points 4..8 units in front of them; the observations get isotropic pixel noise (``--noise``
pixels) and the start is the true pose perturbed by about ``--rot-deg`` degrees and ``--trans``
units.

Examples::

    python examples/pnp_refinement.py
    python examples/pnp_refinement.py --n-problems 4096 --points 16
    python examples/pnp_refinement.py --n-problems 256 --json
"""
from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
import torch

import torchlie
from torchlie import SE3

F64 = torch.float64


def make_problems(B, P, noise, rot_deg, trans, gen):
    """(K, world points (B, P, 3), observations (B, P, 2), true poses, start poses)."""
    K = torch.tensor([[520.0, 0.0, 320.0], [0.0, 520.0, 240.0], [0.0, 0.0, 1.0]], dtype=F64)
    pc = torch.rand(B, P, 3, generator=gen, dtype=F64) * 2 - 1
    pc[..., 2] = 4 + 4 * torch.rand(B, P, generator=gen, dtype=F64)
    X_true = SE3.exp(0.5 * torch.randn(B, 6, generator=gen, dtype=F64))
    pw = SE3.act(SE3.inv(X_true)[:, None], pc)
    h = pc @ K.T
    uv = h[..., :2] / h[..., 2:] + noise * torch.randn(B, P, 2, generator=gen, dtype=F64)
    dv = torch.cat([trans * torch.randn(B, 3, generator=gen, dtype=F64),
                    math.radians(rot_deg) * torch.randn(B, 3, generator=gen, dtype=F64)], -1)
    return K, pw, uv, X_true, SE3.retract(X_true, dv)


def refine(X, pw, uv, K, iters=10, mu0=1e-4, tol=1e-10):
    """Levenberg-Marquardt on SE(3), all problems at once (per-problem damping and acceptance).
    Stops when no problem's Gauss-Newton model predicts a relative cost decrease of tol or more."""
    H, g, cost = SE3.project_normal_equations(X, pw, uv, K)
    mu = torch.full(cost.shape, mu0, dtype=X.dtype)
    for _ in range(iters):
        # (H + mu diag(H)) delta = -g by one fused batched Cholesky solve
        delta = -torchlie.solve_spd(H, g, mu[:, None] * H.diagonal(dim1=-2, dim2=-1))[0]
        # the model's decrease: cost - (cost + 2 g.delta + delta^T H delta)
        predicted = -(2 * (g * delta).sum(-1) + (delta[:, None, :] @ H @ delta[..., None])[:, 0, 0])
        if not bool((predicted >= tol * cost).any()):
            break
        Xn = SE3.retract(X, delta)
        Hn, gn, cn = SE3.project_normal_equations(Xn, pw, uv, K)
        ok = cn < cost  # False for NaN (a failed factorisation)
        X = torch.where(ok[:, None, None], Xn, X)
        H = torch.where(ok[:, None, None], Hn, H)
        g = torch.where(ok[:, None], gn, g)
        cost = torch.where(ok, cn, cost)
        mu = torch.where(ok, mu * 0.1, mu * 10)
    return X, cost


def opencv_loop(pw, uv, K, X0):
    import cv2

    Kn, dist = K.numpy(), np.zeros(5)
    rv0, tv0 = torchlie.SO3.log(X0[:, :3, :3]).numpy(), X0[:, :3, 3].numpy()  # OpenCV's rvec, tvec
    pwn, uvn = pw.numpy(), uv.numpy()
    out = np.empty((len(pwn), 6))
    for b in range(len(pwn)):
        r, t = cv2.solvePnPRefineLM(pwn[b], uvn[b], Kn, dist, rv0[b].reshape(3, 1).copy(),
                                    tv0[b].reshape(3, 1).copy())
        out[b, :3], out[b, 3:] = r.ravel(), t.ravel()
    return out


def pose_of_opencv(rt):
    rt = torch.as_tensor(rt, dtype=F64)
    X = SE3.identity(rt.shape[0], dtype=F64).clone()
    X[:, :3, :3] = torchlie.SO3.exp(rt[:, :3])
    X[:, :3, 3] = rt[:, 3:]
    return X


def costs(X, pw, uv, K):
    h = SE3.act(X[:, None], pw) @ K.T
    return ((h[..., :2] / h[..., 2:] - uv) ** 2).sum((-1, -2))


def timed(fn):
    """(fn(), wall seconds)."""
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n-problems", type=int, default=4096)
    ap.add_argument("--points", type=int, default=64)
    ap.add_argument("--noise", type=float, default=0.5, help="pixel noise (standard deviation)")
    ap.add_argument("--rot-deg", type=float, default=3.0, help="start perturbation of the rotation")
    ap.add_argument("--trans", type=float, default=0.05, help="start perturbation of the translation")
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-opencv", action="store_true")
    ap.add_argument("--json", action="store_true", help="also print the results as one JSON line (the last)")
    args = ap.parse_args(argv)

    gen = torch.Generator().manual_seed(args.seed)
    K, pw, uv, X_true, X0 = make_problems(args.n_problems, args.points, args.noise, args.rot_deg, args.trans, gen)
    threads = torch.get_num_threads()
    res = {"n_problems": args.n_problems, "points": args.points, "threads": threads}
    refine(X0[:8], pw[:8], uv[:8], K, 2)  # warm-up (first-call initialisation) outside the timing
    t_lie = t_lie1 = t_cv = math.inf
    for _ in range(args.repeat):  # interleaved: torchlie (all threads), torchlie (1 thread), OpenCV
        (X, cost), t = timed(lambda: refine(X0, pw, uv, K, args.iters))
        t_lie = min(t_lie, t)
        torch.set_num_threads(1)
        _, t = timed(lambda: refine(X0, pw, uv, K, args.iters))
        torch.set_num_threads(threads)
        t_lie1 = min(t_lie1, t)
        if not args.no_opencv:
            rt, t = timed(lambda: opencv_loop(pw, uv, K, X0))
            t_cv = min(t_cv, t)
    c_lie = costs(X, pw, uv, K)
    rmse = lambda c: (c / args.points).sqrt()  # noqa: E731
    res.update(torchlie_s=t_lie, torchlie_1thread_s=t_lie1, rmse_torchlie_median=rmse(c_lie).median().item(),
               rmse_start_median=rmse(costs(X0, pw, uv, K)).median().item(),
               rot_error_deg_median=math.degrees(torchlie.SO3.log(
                   X[:, :3, :3] @ X_true[:, :3, :3].mT).norm(dim=-1).median().item()))
    rows = [("torchlie (LM, fused normal equations)", f"{threads}", t_lie, res["rmse_torchlie_median"]),
            ("torchlie", "1", t_lie1, res["rmse_torchlie_median"])]
    if not args.no_opencv:
        c_cv = costs(pose_of_opencv(rt), pw, uv, K)
        rel = (c_lie - c_cv) / c_cv
        res.update(opencv_s=t_cv, rmse_opencv_median=rmse(c_cv).median().item(),
                   cost_rel_diff_max=rel.abs().max().item(), torchlie_higher_cost=int((rel > 1e-9).sum()),
                   speedup=t_cv / t_lie, speedup_1thread=t_cv / t_lie1)
        rows.append(("cv2.solvePnPRefineLM loop", "1", t_cv, res["rmse_opencv_median"]))
    print(f"{args.n_problems} PnP problems x {args.points} points, noise {args.noise} px, start "
          f"~{args.rot_deg} deg / {args.trans}: start RMSE {res['rmse_start_median']:.3g} px (median)\n")
    print("| method | threads | time | per problem | median RMSE (px) |")
    print("|---|---:|---:|---:|---:|")
    for name, th, t, r in rows:
        print(f"| {name} | {th} | {t * 1e3:.1f} ms | {t / args.n_problems * 1e6:.2f} µs | {r:.6g} |")
    if not args.no_opencv:
        print(f"\nspeed-up over the OpenCV loop: {res['speedup']:.1f}x ({threads} threads), "
              f"{res['speedup_1thread']:.1f}x (1 thread); final costs agree to "
              f"{res['cost_rel_diff_max']:.1e} relative (torchlie higher by > 1e-9 on "
              f"{res['torchlie_higher_cost']} problems)")
    if args.json:  # the last line: one JSON object
        print(json.dumps(res))
    return res


if __name__ == "__main__":
    main()
