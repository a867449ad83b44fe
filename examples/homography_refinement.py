#!/usr/bin/env python
"""Batched homography refinement on SL(3) with torchlie.

Thousands of independent homography problems are refined *at once* by
Levenberg-Marquardt on the group SL(3):

    H  <-  exp(delta) H                      (torchlie.SL3.retract)
    r  =   act(H, x_src) - x_dst             (torchlie.SL3.act, with dehomogenisation)
    J  =   d act(exp(delta) H, x_src)/d delta (torchlie.SL3.act_jacobian, (..., 2, 8))

with the normal equations J^T J, J^T r from one fused pass over the points
(torchlie.SL3.act_normal_equations) and one batched damped 8x8 Cholesky solve
(torchlie.solve_spd) per iteration, in Hartley-normalised coordinates
(torchlie.hartley_normalize; H is conjugated by the two normalising similarities,
rescaled to det 1, refined, and mapped back).  Steps that do not lower a problem's cost are
rejected per problem; a problem stops when the Gauss-Newton model predicts a
relative cost decrease below ``--tol``.  The default start is a batched normalised
DLT (``torchlie.SL3.dlt``; ``--init kornia`` uses kornia's ``find_homography_dlt`` instead,
``--init perturbed`` the ground truth perturbed on SL(3)).  All problems are solved in one
batch (``--chunk N`` splits them into batches of N).  Gross outliers (``--outliers FRAC``) are handled by robust IRLS
weights: Cauchy (default; started from three Cauchy-reweighted DLT solves, with the
kernel scale annealed from 64 px down to 2.5 sigma) or Huber.

The same data are solved by

* ``cv2.findHomography(src, dst, 0)`` -- least squares DLT + OpenCV's own LM
  refinement of the same one-way transfer error, one call per problem, and
* ``kornia.geometry.homography.find_homography_dlt_iterated`` (batched IRLS DLT),

and the reprojection RMSE against the *noisy observed* points (per problem:
sqrt(mean_i ||H x_i - y_i||^2), inliers only when outliers are present) and the
wall and CPU time of each (best of ``--repeat`` interleaved runs) are printed as a
markdown table.  torch uses its default intra-op threads (all cores); the OpenCV
loop is single-threaded, so the CPU-time column is the like-for-like single-core
comparison (``--threads 1`` runs torchlie on one core too).

Synthetic data (no downloads): a pinhole camera (640x480, random focal length)
looks at a tilted plane n^T X = d and moves by (R, t); the induced homography is
H = K (R + t n^T / d) K^-1, normalised to det 1.  Correspondences are drawn
uniformly in the first frame (kept only where both views see the plane in front
of the camera and the second view is inside the frame) and the second-view points
get isotropic Gaussian noise (sigma = 1 px by default).  Noise is added to the
destination points only, so the one-way transfer error minimised by both
torchlie and OpenCV is the maximum-likelihood objective.

``--photometric`` additionally aligns image patches directly on intensities
(ESM or inverse-compositional updates on SL(3)) with
``kornia.geometry.transform.warp_perspective`` on a synthetic textured image,
and checks that autograd gradients flowing through ``SL3.exp`` / ``SL3.act``
match the analytic Gauss-Newton gradient.

Examples::

    python examples/homography_refinement.py
    python examples/homography_refinement.py --outliers 0.2
    python examples/homography_refinement.py --init perturbed --plot errors.png
    python examples/homography_refinement.py --photometric --n-problems 512
    python examples/homography_refinement.py --n-problems 256 --json
"""
from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
import torch

import torchlie

SL3 = torchlie.SL3
WIDTH, HEIGHT = 640, 480


# --------------------------------------------------------------------------------------
# Synthetic data
# --------------------------------------------------------------------------------------
def _skew(w):
    z = torch.zeros_like(w[..., 0])
    return torch.stack([z, -w[..., 2], w[..., 1],
                        w[..., 2], z, -w[..., 0],
                        -w[..., 1], w[..., 0], z], -1).reshape(*w.shape[:-1], 3, 3)


def _rodrigues(w):
    """Rotation matrices from axis-angle vectors (B,3) (plain torch, used only to make data)."""
    th = w.norm(dim=-1, keepdim=True).unsqueeze(-1)
    K = _skew(w)
    I = torch.eye(3, dtype=w.dtype).expand_as(K)
    th = th.clamp_min(1e-12)
    return I + torch.sin(th) / th * K + (1 - torch.cos(th)) / th ** 2 * (K @ K)


def _random_unit(B, gen, dtype):
    v = torch.randn(B, 3, generator=gen, dtype=dtype)
    return v / v.norm(dim=-1, keepdim=True)


def _uniform(shape, lo, hi, gen, dtype):
    return lo + (hi - lo) * torch.rand(*shape, generator=gen, dtype=dtype)


def normalise_det(H):
    """Scale homographies to det(H) = 1 (the SL(3) representative; sign-safe cube root)."""
    a, b, c = H[..., 0, 0], H[..., 0, 1], H[..., 0, 2]
    d, e, f = H[..., 1, 0], H[..., 1, 1], H[..., 1, 2]
    g, h, i = H[..., 2, 0], H[..., 2, 1], H[..., 2, 2]
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)   # closed form (LU is slow for 3x3)
    s = torch.sign(det) * det.abs().clamp_min(1e-300).pow(1.0 / 3.0)
    return H / s[..., None, None]


def transfer(H, p):
    """Plain-torch homography warp (for evaluation, independent of torchlie)."""
    q = p @ H[..., :2, :2].transpose(-1, -2) + H[..., None, :2, 2]
    w = p @ H[..., 2:3, :2].transpose(-1, -2) + H[..., None, 2:3, 2]
    return q / w


def make_problems(B, N, sigma, outlier_frac, gen, dtype=torch.float64):
    """B homography problems of N correspondences each. Returns a dict of tensors."""
    out = {k: [] for k in ("H", "src", "dst_true", "dst")}
    have = 0
    M = 4 * N  # candidate points per problem, rejection-sampled
    while have < B:
        b = max(2 * (B - have), 64)
        f = _uniform((b,), 400.0, 900.0, gen, dtype)
        K = torch.zeros(b, 3, 3, dtype=dtype)
        K[:, 0, 0] = f
        K[:, 1, 1] = f
        K[:, 0, 2] = WIDTH / 2 + _uniform((b,), -20, 20, gen, dtype)
        K[:, 1, 2] = HEIGHT / 2 + _uniform((b,), -20, 20, gen, dtype)
        K[:, 2, 2] = 1.0
        # plane n^T X = d in camera-1 coordinates, tilted up to 50 deg from fronto-parallel
        tilt_axis = _random_unit(b, gen, dtype)
        tilt_axis[:, 2] = 0
        tilt_axis = tilt_axis / tilt_axis.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        tilt = _uniform((b, 1), 0.0, math.radians(50.0), gen, dtype)
        Rt = _rodrigues(tilt_axis * tilt)
        n = Rt[:, :, 2]                                     # unit normal, n_z > 0
        d = _uniform((b,), 2.0, 10.0, gen, dtype)
        # camera motion X2 = R X1 + t: rotation up to 15 deg, translation up to 0.4 d
        R = _rodrigues(_random_unit(b, gen, dtype) * _uniform((b, 1), 0.0, math.radians(15.0), gen, dtype))
        t = _random_unit(b, gen, dtype) * (d[:, None] * _uniform((b, 1), 0.02, 0.4, gen, dtype))
        A = R + t[:, :, None] * n[:, None, :] / d[:, None, None]
        H = K @ A @ torch.linalg.inv(K)
        # candidate points in frame 1
        x1 = torch.stack([_uniform((b, M), 0, WIDTH, gen, dtype), _uniform((b, M), 0, HEIGHT, gen, dtype)], -1)
        x1h = torch.cat([x1, torch.ones_like(x1[..., :1])], -1)
        rays = x1h @ torch.linalg.inv(K).transpose(-1, -2)            # K^-1 x
        denom = (rays * n[:, None, :]).sum(-1)
        lam = d[:, None] / denom                                      # depth along the ray
        X1 = rays * lam[..., None]
        X2 = X1 @ R.transpose(-1, -2) + t[:, None, :]
        x2 = transfer(H, x1)
        ok = (lam > 0.1) & (X2[..., 2] > 0.1) & (x2[..., 0] > 0) & (x2[..., 0] < WIDTH) \
            & (x2[..., 1] > 0) & (x2[..., 1] < HEIGHT)
        good = ok.sum(-1) >= N
        # keep the first N valid candidates of each good problem
        order = torch.argsort((~ok).to(torch.int8), dim=-1, stable=True)[:, :N]
        x1 = torch.gather(x1, 1, order[..., None].expand(-1, -1, 2))[good]
        x2 = torch.gather(x2, 1, order[..., None].expand(-1, -1, 2))[good]
        H = H[good]
        take = min(B - have, H.shape[0])
        out["H"].append(normalise_det(H[:take]))
        out["src"].append(x1[:take])
        out["dst_true"].append(x2[:take])
        have += take
    P = {k: torch.cat(v)[:B] for k, v in out.items() if v}
    dst = P["dst_true"] + sigma * torch.randn(P["dst_true"].shape, generator=gen, dtype=dtype)
    inlier = torch.ones(B, N, dtype=torch.bool)
    n_out = int(round(outlier_frac * N))
    if n_out > 0:
        idx = torch.argsort(torch.rand(B, N, generator=gen), dim=-1)[:, :n_out]
        inlier.scatter_(1, idx, False)
        junk = torch.stack([_uniform((B, N), 0, WIDTH, gen, dtype), _uniform((B, N), 0, HEIGHT, gen, dtype)], -1)
        dst = torch.where(inlier[..., None], dst, junk)
    P["dst"] = dst
    P["inlier"] = inlier
    return P


# --------------------------------------------------------------------------------------
# torchlie Levenberg-Marquardt on SL(3)
# --------------------------------------------------------------------------------------
def hartley(p):
    """Similarity T (B,3,3) with T p zero-mean and mean distance sqrt(2); returns (T, T p)."""
    return torchlie.hartley_normalize(p)


def _sim_inv(T):
    s = T[..., 0, 0]
    Ti = torch.zeros_like(T)
    Ti[..., 0, 0] = 1 / s
    Ti[..., 1, 1] = 1 / s
    Ti[..., :2, 2] = -T[..., :2, 2] / s[..., None]
    Ti[..., 2, 2] = 1.0
    return Ti


def robust_rho_weight(e2, kind, c):
    """Robust cost rho(e) and IRLS weight w(e) of squared residual norms e2 (..., N); c broadcasts."""
    if kind == "none":
        return 0.5 * e2, torch.ones_like(e2)
    c2 = c * c
    if kind == "cauchy":
        u = e2 / c2
        return 0.5 * c2 * torch.log1p(u), 1.0 / (1.0 + u)
    if kind == "huber":
        e = e2.clamp_min(1e-300).sqrt()
        small = e <= c
        rho = torch.where(small, 0.5 * e2, c * (e - 0.5 * c))
        w = torch.where(small, torch.ones_like(e), c / e)
        return rho, w
    raise ValueError(kind)


class Profile:
    def __init__(self, on):
        self.on = on
        self.t = {}

    def __call__(self, key):
        prof = self

        class _Ctx:
            def __enter__(self_):
                self_.t0 = time.perf_counter() if prof.on else 0.0

            def __exit__(self_, *a):
                if prof.on:
                    prof.t[key] = prof.t.get(key, 0.0) + time.perf_counter() - self_.t0
        return _Ctx()


def dlt_normalised(s_n, d_n, weights=None):
    """Batched (optionally weighted) normalised DLT -> (B,3,3) of det 1 (torchlie.SL3.dlt: the
    Hartley-normalised smallest-eigenvector DLT, one fused C++ pass over the problems).
    ``weights`` (B,N) scale each correspondence's squared algebraic residual."""
    return SL3.dlt(s_n, d_n, weights)


def lm_sl3_normalised(Hn, s_n, d_n, iters=15, robust="none", scale=None, gnc_start=None,
                      prof: Profile | None = None, tol=1e-7):
    """Batched Levenberg-Marquardt on SL(3) for B problems at once (normalised coordinates).

    Hn (B,3,3) det-1 homographies, s_n/d_n (B,N,2) source/destination points.  Each
    iteration: residuals from SL3.act, Jacobians from SL3.act_jacobian (B,N,2,8), the
    8x8 normal equations by one batched matmul, a batched Cholesky solve of the damped
    system, and the update H <- exp(delta) H by SL3.retract; steps that do not lower a
    problem's cost are rejected (and its damping raised) per problem.  ``scale`` (B,1)
    is the robust kernel scale in normalised units; with ``gnc_start`` (B,1) it is
    annealed geometrically from that value down to ``scale`` over the first half of
    the iterations (graduated non-convexity).
    """
    prof = prof or Profile(False)
    B, N = s_n.shape[:2]
    dtype = Hn.dtype
    lam = torch.full((B,), 1e-4, dtype=dtype)
    ones = torch.ones(B, N, dtype=dtype)
    active = torch.ones(B, dtype=torch.bool)
    n_anneal = max(1, iters // 2)

    def scale_at(it):
        if robust == "none":
            return None, True
        if gnc_start is None:
            return scale, True
        a = min(it / n_anneal, 1.0)
        return gnc_start * (scale / gnc_start) ** a, a >= 1.0

    def cost_of(H, c):
        if robust == "none":
            # least squares: the fused pass gives the cost together with the normal equations
            # at H, which the next iteration reuses if the step is accepted
            with prof("normal_eqs"):
                A_, g_, wrss = SL3.act_normal_equations(H, s_n, d_n, ones)
            return (A_, g_), 0.5 * wrss, None
        with prof("act"):
            r = SL3.act(H[:, None], s_n) - d_n                     # (B,N,2)
        with prof("cost"):
            e2 = r[..., 0] * r[..., 0] + r[..., 1] * r[..., 1]    # (B,N)
            rho, w = robust_rho_weight(e2, robust, c)
            return r, rho.sum(-1), w

    c, final = scale_at(0)
    r, cost, w = cost_of(Hn, c)
    n_run = 0
    for it in range(iters):
        c_new, final = scale_at(it)
        if robust != "none" and gnc_start is not None and it > 0 and it <= n_anneal:
            c = c_new                               # robust scale changed: re-evaluate at the current H
            r, cost, w = cost_of(Hn, c)
        with prof("normal_eqs"):
            # J^T W J (B,8,8) and J^T W r (B,8) in one fused C++ pass over the points: the
            # Jacobians J_i = SL3.act_jacobian(H, s_i) (2x8) are never materialised
            if robust == "none":
                A, g = r                                # computed with the cost at Hn
            else:
                A, g, _ = SL3.act_normal_equations(Hn, s_n, d_n, w)
            g = g[..., None]
        with prof("solve"):
            damp = lam[:, None] * torch.diagonal(A, dim1=-2, dim2=-1) + 1e-12     # Marquardt: lam diag(A)
            delta, info = torchlie.solve_spd(A, g[..., 0], damp)      # fused batched Cholesky of A + diag(damp)
            delta = torch.where(((info == 0) & active)[:, None], -delta, torch.zeros_like(delta))
            # decrease of the quadratic model, relative to the cost: -(g^T d + d^T A d / 2) / cost,
            # with A d = -g - damp * d from the damped system: = (-g^T d + damp d^2) / 2
            gd = (g[..., 0] * delta).sum(-1)
            pred = 0.5 * (-gd + (damp * delta * delta).sum(-1)) / cost.clamp_min(1e-300)
            if final:
                # converged by the model: the step would lower the cost by less than tol (relative),
                # so the current estimate is kept and the step is not even evaluated
                active = active & ~(pred < tol)
                if not bool(active.any()):
                    n_run = it + 1
                    break
                delta = torch.where(active[:, None], delta, torch.zeros_like(delta))
        with prof("retract"):
            Hc = SL3.retract(Hn, delta)
        rc, cost_c, wc = cost_of(Hc, c)
        with prof("bookkeeping"):
            accept = (cost_c < cost) & active
            Hn = torch.where(accept[:, None, None], Hc, Hn)
            if robust == "none":
                r = tuple(torch.where(accept.reshape(-1, *[1] * (x.dim() - 1)), xc, x) for xc, x in zip(rc, r))
            else:
                r = torch.where(accept[:, None, None], rc, r)
            if w is not None:
                w = torch.where(accept[:, None], wc, w)
            rel = (cost - cost_c) / cost.clamp_min(1e-300)
            cost = torch.where(accept, cost_c, cost)
            lam = torch.where(accept, (lam * 0.1).clamp_min(1e-12), (lam * 10.0).clamp_max(1e12))
            n_run = it + 1
            if final:
                # converged: the Gauss-Newton model predicts (or the step achieved) a relative
                # cost change below tol, the step is negligible, or the damping is at its ceiling
                done = (rel.abs() < tol) | (delta.abs().amax(-1) < 1e-14) | (lam >= 1e12)
                active = active & ~done
                if not bool(active.any()):
                    break
    return Hn, {"iterations": n_run, "unconverged": int(active.sum())}


def refine_homographies(src, dst, init="dlt", H0=None, iters=15, robust="none", scale_px=2.5,
                        gnc_start_px=None, prof: Profile | None = None, tol=1e-7, chunk=0):
    """Full torchlie pipeline: Hartley-normalise, initialise, LM on SL(3), map back.

    init: "dlt" (batched normalised DLT, in this file), "kornia" (kornia find_homography_dlt
    on pixel coordinates) or "given" (use H0, pixel coordinates).  Returns (H, H_init, info)
    with H_init the initial estimate in pixel coordinates.

    ``chunk`` > 0 processes the problems that many at a time (each chunk fully batched). The
    default, one batch, is the fastest: the fused passes (Hartley normalisation, DLT, normal
    equations, the damped Cholesky solve) form no per-point Jacobian buffer, and every torch op
    of the solver then runs once per iteration instead of once per chunk.
    """
    B = src.shape[0]
    if chunk and B > chunk:
        outs = [refine_homographies(src[i:i + chunk], dst[i:i + chunk], init,
                                    None if H0 is None else H0[i:i + chunk], iters, robust, scale_px,
                                    gnc_start_px, prof, tol, chunk=0) for i in range(0, B, chunk)]
        info = {"iterations": max(o[2]["iterations"] for o in outs),
                "unconverged": sum(o[2]["unconverged"] for o in outs)}
        return torch.cat([o[0] for o in outs]), torch.cat([o[1] for o in outs]), info
    prof = prof or Profile(False)
    with prof("normalise"):
        (T1, s_n), (T2, d_n) = hartley(src), hartley(dst)
        T1i, T2i = _sim_inv(T1), _sim_inv(T2)
    with prof("init"):
        if init == "dlt":
            Hn0 = dlt_normalised(s_n, d_n)
            if robust != "none" and gnc_start_px is not None:
                # robust start: a few Cauchy-reweighted DLT solves with a shrinking scale
                # (IRLS on the algebraic fit; cheap, and it rescues starts that outliers wrecked)
                s2_ = T2[:, 0, 0:1]
                for c_px in (gnc_start_px, gnc_start_px / 4, gnc_start_px / 16):
                    r_ = SL3.act(Hn0[:, None], s_n) - d_n
                    e2 = r_[..., 0] * r_[..., 0] + r_[..., 1] * r_[..., 1]
                    Hn0 = dlt_normalised(s_n, d_n, 1.0 / (1.0 + e2 / (s2_ * c_px) ** 2))
        else:
            if init == "kornia":
                from kornia.geometry.homography import find_homography_dlt
                H0 = find_homography_dlt(src, dst)
            Hn0 = normalise_det(T2 @ H0 @ T1i)   # conjugate by the normalising similarities
    s2 = T2[:, 0, 0:1]                               # px -> normalised residual units (B,1)
    Hn, info = lm_sl3_normalised(Hn0, s_n, d_n, iters=iters, robust=robust, scale=s2 * scale_px,
                                 gnc_start=None if gnc_start_px is None else s2 * gnc_start_px, prof=prof,
                                 tol=tol)
    with prof("normalise"):
        H = normalise_det(T2i @ Hn @ T1)
        H_init = normalise_det(T2i @ Hn0 @ T1)
    return H, H_init, info


# --------------------------------------------------------------------------------------
# Baselines and evaluation
# --------------------------------------------------------------------------------------
def opencv_loop(src, dst):
    import cv2
    S = src.numpy()
    D = dst.numpy()
    B = S.shape[0]
    out = np.zeros((B, 3, 3))
    for b in range(B):
        H, _ = cv2.findHomography(S[b], D[b], 0)
        out[b] = H if H is not None else np.nan
    return torch.from_numpy(out)


def opencv_ransac_loop(src, dst, thresh=3.0):
    import cv2
    S = src.numpy()
    D = dst.numpy()
    out = np.zeros((S.shape[0], 3, 3))
    for b in range(S.shape[0]):
        H, _ = cv2.findHomography(S[b], D[b], cv2.RANSAC, thresh)
        out[b] = H if H is not None else np.nan
    return normalise_det(torch.from_numpy(out))


def kornia_iterated(src, dst):
    from kornia.geometry.homography import find_homography_dlt_iterated
    w = torch.ones(src.shape[:2], dtype=src.dtype)
    return find_homography_dlt_iterated(src, dst, w, soft_inl_th=3.0, n_iter=5)


def timed(fn, *a, **k):
    """(result, wall seconds, CPU seconds of this process)."""
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn(*a, **k)
    return out, time.perf_counter() - t0, time.process_time() - c0


def rmse_per_problem(H, src, dst, mask):
    e2 = ((transfer(H, src) - dst) ** 2).sum(-1)
    m = mask.to(e2.dtype)
    r = torch.sqrt((e2 * m).sum(-1) / m.sum(-1))
    return torch.where(torch.isfinite(r), r, torch.full_like(r, float("inf")))


def _stats(r):
    fin = torch.isfinite(r)
    mean = r[fin].mean().item() if fin.all() else float("inf")
    return r.median().item(), mean


# --------------------------------------------------------------------------------------
# Photometric alignment (ESM / inverse compositional on SL(3))
# --------------------------------------------------------------------------------------
def textured_image(gen, h=HEIGHT, w=WIDTH):
    """Smooth multi-scale random noise plus random shapes, values in [0, 1], (1,1,h,w)."""
    import cv2
    from kornia.filters import gaussian_blur2d
    rng = np.random.default_rng(int(torch.randint(0, 2 ** 31 - 1, (1,), generator=gen)))
    img = torch.zeros(1, 1, h, w, dtype=torch.float32)
    for s, a in [(2.0, 0.3), (5.0, 0.6), (12.0, 1.0)]:
        noise = torch.randn(1, 1, h, w, generator=gen)
        k = int(6 * s) | 1
        blurred = gaussian_blur2d(noise, (k, k), (s, s))
        img += a * blurred / blurred.std()
    canvas = np.zeros((h, w), np.float32)
    for _ in range(60):
        col = float(rng.uniform(-1, 1))
        if rng.random() < 0.5:
            x0, y0 = rng.integers(0, w), rng.integers(0, h)
            cv2.rectangle(canvas, (int(x0), int(y0)), (int(x0 + rng.integers(10, 80)), int(y0 + rng.integers(10, 80))),
                          col, -1)
        else:
            cv2.circle(canvas, (int(rng.integers(0, w)), int(rng.integers(0, h))), int(rng.integers(5, 40)), col, -1)
    img += torch.from_numpy(canvas)[None, None]
    img = gaussian_blur2d(img, (9, 9), (1.5, 1.5))
    img = (img - img.min()) / (img.max() - img.min())
    return img


def run_photometric(args, gen):
    """Direct (intensity) alignment of B patches, all at once, on SL(3)."""
    from kornia.filters import gaussian_blur2d, spatial_gradient
    from kornia.geometry.transform import warp_perspective
    B, P = args.n_patches, args.patch
    dt = torch.float32
    img = textured_image(gen)
    img_b = img.expand(B, -1, -1, -1)
    half = (P - 1) / 2.0
    # template pixel (u,v) in [0,P-1]^2  <->  normalised template coords x_n = (u - half)/half in [-1,1]^2
    N = torch.tensor([[1 / half, 0, -1.0], [0, 1 / half, -1.0], [0, 0, 1]], dtype=torch.float64)
    corners_n = torch.tensor([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]], dtype=torch.float64)
    # ground truth: H_gt maps normalised template coords -> image pixels; corners perturbed by up to `pert` px
    margin = half + 3 * args.photo_perturb + 10
    cx = _uniform((B,), margin, WIDTH - margin, gen, torch.float64)
    cy = _uniform((B,), margin, HEIGHT - margin, gen, torch.float64)
    centre = torch.stack([cx, cy], -1)
    box = centre[:, None, :] + half * corners_n[None]
    noisy_box = box + args.photo_perturb * torch.randn(B, 4, 2, generator=gen, dtype=torch.float64)
    from kornia.geometry.transform import get_perspective_transform
    H_gt = normalise_det(get_perspective_transform(corners_n.expand(B, 4, 2), noisy_box))
    # initial estimate: the unperturbed, axis-aligned box (pure translation + scale)
    H0 = normalise_det(get_perspective_transform(corners_n.expand(B, 4, 2), box))

    def warp(H):  # image sampled at act(H, x_n(u,v)) on the template pixel grid, (B,1,P,P)
        M = torch.linalg.inv(H @ N).to(dt)
        return warp_perspective(img_b, M, (P, P), align_corners=True)

    T = warp(H_gt)
    T = T + args.photo_noise * torch.randn(T.shape, generator=gen)
    # steepest-descent pieces, in normalised template coordinates
    u = torch.arange(P, dtype=torch.float64)
    gy, gx = torch.meshgrid(u, u, indexing="ij")
    x_n = torch.stack([(gx - half) / half, (gy - half) / half], -1).reshape(-1, 2)   # (P*P,2)
    Jw = SL3.act_jacobian(SL3.identity(dtype=torch.float64), x_n).to(dt)            # (P*P,2,8)
    interior = torch.zeros(P, P, dtype=torch.bool)
    interior[2:-2, 2:-2] = True
    interior = interior.reshape(-1)

    def grad_n(I):  # image gradient w.r.t. normalised template coords, (B,P*P,2)
        g = spatial_gradient(I, normalized=True)[:, 0]          # (B,2,P,P): d/du, d/dv per pixel
        return (g * half).permute(0, 2, 3, 1).reshape(I.shape[0], -1, 2)

    def steepest(gr):  # (B,P*P,2) image gradients -> (B,P*P,8) rows of J = grad . d act/d delta
        return gr[..., 0:1] * Jw[None, :, 0, :] + gr[..., 1:2] * Jw[None, :, 1, :]

    def corner_err(H):
        return (SL3.act(H[:, None], corners_n) - SL3.act(H_gt[:, None], corners_n)).norm(dim=-1).mean(-1)

    err0 = corner_err(H0)
    H = H0.clone()
    gT = grad_n(T)
    Tf = T.reshape(B, -1)
    method = args.photo_method
    if method == "ic":
        SD = steepest(gT * interior[None, :, None])
        Hess = (SD.transpose(1, 2) @ SD).double()
        Lc = torch.linalg.cholesky(Hess + 1e-9 * torch.eye(8, dtype=torch.float64))
    t0 = time.perf_counter()
    n_it = 0
    for it in range(args.photo_iters):
        Iw = warp(H)
        e = (Iw.reshape(B, -1) - Tf) * interior
        valid = (Iw.reshape(B, -1) > 0).to(dt)                 # drop samples that left the image
        e = e * valid
        if method == "ic":
            g = (e[:, None, :] @ SD)[:, 0].double()
            delta = torch.cholesky_solve(g[..., None], Lc)[..., 0]
            H = normalise_det(SL3.compose(H, SL3.exp(-delta)))           # W <- W o W(delta)^-1
        else:  # ESM: mean of warped-image and template gradients
            gI = grad_n(Iw)
            SD = steepest((0.5 * (interior * valid))[..., None] * (gI + gT))
            A = (SD.transpose(1, 2) @ SD).double()
            g = (e[:, None, :] @ SD)[:, 0].double()
            delta = -torch.linalg.solve(A + 1e-9 * torch.eye(8, dtype=torch.float64), g[..., None])[..., 0]
            H = normalise_det(SL3.compose(H, SL3.exp(delta)))            # W <- W o W(delta)
        n_it = it + 1
        if float(delta.abs().max()) < 1e-6:                             # all patches converged
            break
    t_photo = time.perf_counter() - t0
    err1 = corner_err(H)

    # Autograd check: gradient of 0.5 ||I(W(x; H exp(d))) - T||^2 at d = 0, flowing through SL3.exp
    # (warp_perspective path) and through SL3.act (grid_sample path), against the analytic J^T e.
    nb = min(B, 8)
    Hc = H0[:nb].clone()
    d = torch.zeros(Hc.shape[0], 8, dtype=torch.float64, requires_grad=True)
    Hd = SL3.compose(Hc, SL3.exp(d))
    Iw = warp_perspective(img_b[:nb], torch.linalg.inv(Hd @ N).to(dt), (P, P), align_corners=True)
    e = (Iw - T[:nb]).reshape(nb, -1) * interior
    (0.5 * (e * e).sum()).backward()
    g_exp = d.grad.clone()
    d2 = torch.zeros(Hc.shape[0], 8, dtype=torch.float64, requires_grad=True)
    pts = SL3.act(SL3.compose(Hc, SL3.exp(d2))[:, None], x_n[None])               # (nb,P*P,2) pixels
    grid = torch.stack([pts[..., 0] / (WIDTH - 1) * 2 - 1, pts[..., 1] / (HEIGHT - 1) * 2 - 1], -1)
    Iw2 = torch.nn.functional.grid_sample(img_b[:nb], grid.to(dt).reshape(nb, P, P, 2), align_corners=True)
    e2 = (Iw2 - T[:nb]).reshape(nb, -1) * interior
    (0.5 * (e2 * e2).sum()).backward()
    g_act = d2.grad.clone()
    with torch.no_grad():
        gI = grad_n(Iw.detach())
        SDa = steepest(gI * interior[None, :, None])
        g_an = (e.detach()[:, None, :] @ SDa)[:, 0].double()
    cos = lambda a, b: (torch.nn.functional.cosine_similarity(a, b, dim=-1)).min().item()
    return {
        "corner_err_before_px": err0.median().item(),
        "corner_err_after_px": err1.median().item(),
        "corner_err_before_mean_px": err0.mean().item(),
        "corner_err_after_mean_px": err1.mean().item(),
        "photo_converged_frac": (err1 < 0.5).double().mean().item(),
        "photo_time_s": t_photo,
        "photo_iterations": n_it,
        "photo_grad_cos_exp_vs_analytic": cos(g_exp, g_an),
        "photo_grad_cos_act_vs_analytic": cos(g_act, g_an),
        "photo_grad_cos_exp_vs_act": cos(g_exp, g_act),
    }


# --------------------------------------------------------------------------------------
# Main
# --------------------------------------------------------------------------------------
def make_plot(path, res, res_true, outlier_frac, title):
    """Three panels: RMSE vs the noisy observations, difference to OpenCV, error vs the noise-free points."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(16, 4.2))
    fin = lambda r: r[torch.isfinite(r)].numpy()

    def hists(a, data, xlabel, ttl):
        allv = np.concatenate([fin(r) for r in data.values()])
        lo, hi = np.percentile(allv, [0.1, 99.5])
        log = hi / max(lo, 1e-12) > 30
        bins = np.geomspace(max(lo, 1e-6), hi, 80) if log else np.linspace(lo, hi, 80)
        for i, (name, r) in enumerate(data.items()):
            a.hist(np.clip(fin(r), bins[0], bins[-1]), bins=bins, histtype="step", lw=2.2 - 0.35 * i, label=name)
        if log:
            a.set_xscale("log")
        a.set_xlabel(xlabel)
        a.set_ylabel("problems")
        a.set_title(ttl)
        a.legend(fontsize=8)

    inl = " (inliers)" if outlier_frac > 0 else ""
    hists(ax[0], res, "per-problem RMSE vs noisy observed points [px]" + inl, "fit: RMSE vs observations")
    hists(ax[2], res_true, "per-problem RMSE vs noise-free points [px]" + inl, "accuracy: error vs ground truth")
    if "OpenCV findHomography(0)" in res:
        rel = (res["torchlie LM (SL3)"] - res["OpenCV findHomography(0)"]) / res["OpenCV findHomography(0)"]
        rel = fin(rel) * 100
        lo, hi2 = np.percentile(rel, [0.5, 99.5])
        ax[1].hist(np.clip(rel, lo, hi2), bins=80, color="C0")
        ax[1].set_xlabel("(RMSE_torchlie - RMSE_opencv) / RMSE_opencv  [%]")
        ax[1].set_ylabel("problems")
        ax[1].set_title("per-problem difference to OpenCV (< 0: torchlie lower)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n-problems", type=int, default=4096)
    ap.add_argument("--n-points", type=int, default=64)
    ap.add_argument("--sigma", type=float, default=1.0, help="pixel noise std of the observed points")
    ap.add_argument("--outliers", type=float, default=0.0, help="fraction of gross outliers per problem")
    ap.add_argument("--robust", choices=["auto", "none", "huber", "cauchy"], default="auto",
                    help="IRLS kernel (auto: none without outliers, cauchy with)")
    ap.add_argument("--robust-scale", type=float, default=None, help="kernel scale in px (default 2.5 sigma)")
    ap.add_argument("--iters", type=int, default=15, help="max LM iterations (early exit on convergence)")
    ap.add_argument("--tol", type=float, default=1e-7,
                    help="convergence: relative cost decrease (predicted or achieved) below tol")
    ap.add_argument("--init", choices=["dlt", "kornia", "perturbed"], default="dlt",
                    help="dlt: batched normalised DLT (this file); kornia: kornia find_homography_dlt; "
                         "perturbed: ground truth perturbed on SL3")
    ap.add_argument("--chunk", type=int, default=0, help="problems per batched LM call (0: all at once)")
    ap.add_argument("--repeat", type=int, default=5, help="timing repeats (the minimum is reported)")
    ap.add_argument("--perturb", type=float, default=0.05,
                    help="--init perturbed: std of the SL3 tangent perturbation (normalised coords)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=0,
                    help="torch intra-op threads (default 0: torch's default, all cores; 1: the same "
                         "single core as the OpenCV loop -- the CPU-time column compares that case)")
    ap.add_argument("--no-opencv", action="store_true")
    ap.add_argument("--no-kornia", action="store_true")
    ap.add_argument("--ransac", action="store_true", help="also time cv2.findHomography(..., RANSAC)")
    ap.add_argument("--profile", action="store_true", help="break the torchlie time down by stage")
    ap.add_argument("--plot", default=None, metavar="FILE.png")
    ap.add_argument("--photometric", action="store_true", help="also run direct patch alignment")
    ap.add_argument("--photo-method", choices=["esm", "ic"], default="esm")
    ap.add_argument("--n-patches", type=int, default=128)
    ap.add_argument("--patch", type=int, default=64, help="template size in px")
    ap.add_argument("--photo-perturb", type=float, default=6.0, help="corner perturbation std in px")
    ap.add_argument("--photo-noise", type=float, default=0.01, help="template intensity noise std")
    ap.add_argument("--photo-iters", type=int, default=20)
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    gen = torch.Generator().manual_seed(args.seed)
    B, Np = args.n_problems, args.n_points
    P = make_problems(B, Np, args.sigma, args.outliers, gen)
    src, dst, inl = P["src"], P["dst"], P["inlier"]
    robust = args.robust if args.robust != "auto" else ("cauchy" if args.outliers > 0 else "none")
    scale = args.robust_scale if args.robust_scale is not None else 2.5 * args.sigma
    gnc = 64.0 if robust == "cauchy" else None
    iters = args.iters if robust == "none" else max(args.iters, 16)

    # ---- torchlie: normalise + batched DLT + LM on SL3 + map back, timed together
    if args.init == "perturbed":
        T1, _ = hartley(src)
        T2, _ = hartley(P["dst_true"])
        delta = args.perturb * torch.randn(B, 8, generator=gen, dtype=torch.float64)
        H_given = normalise_det(_sim_inv(T2) @ SL3.retract(normalise_det(T2 @ P["H"] @ _sim_inv(T1)), delta) @ T1)
        init = "given"
    else:
        H_given, init = None, args.init
    kw = dict(init=init, iters=iters, robust=robust, scale_px=scale, gnc_start_px=gnc, tol=args.tol,
              chunk=args.chunk)
    w = slice(0, min(B, 64))                      # warm-ups (lazy op loading, allocator, imports)
    refine_homographies(src[w], dst[w], H0=None if H_given is None else H_given[w], **kw)
    if not args.no_opencv:
        opencv_loop(src[w], dst[w])
    if not args.no_kornia:
        kornia_iterated(src[w], dst[w])
    # timing: the methods are interleaved within each repeat (so they see the same machine load),
    # and the best repeat of each is reported
    inf = float("inf")
    t_tl = t_cv = t_k = c_tl = c_cv = c_k = inf
    for rep in range(args.repeat):
        prof = Profile(args.profile and rep == args.repeat - 1)
        (H_tl, H_init, info), t, c = timed(refine_homographies, src, dst, H0=H_given, prof=prof, **kw)
        t_tl, c_tl = min(t_tl, t), min(c_tl, c)
        if not args.no_opencv:
            H_cv, t, c = timed(opencv_loop, src, dst)
            t_cv, c_cv = min(t_cv, t), min(c_cv, c)
        if not args.no_kornia:
            H_k, t, c = timed(kornia_iterated, src, dst)
            t_k, c_k = min(t_k, t), min(c_k, c)
    if not args.no_opencv:
        H_cv = normalise_det(H_cv)
    if not args.no_kornia:
        H_k = normalise_det(H_k)
    init_name = {"dlt": "initial estimate (batched DLT)", "kornia": "initial estimate (kornia DLT)",
                 "perturbed": "initial estimate (perturbed GT)"}[args.init]
    if args.init == "dlt" and gnc is not None:
        init_name = "initial estimate (batched DLT + 3 Cauchy-reweighted DLTs)"

    nan = (float("nan"), float("nan"))
    res, times = {}, {}
    res["torchlie LM (SL3)"] = rmse_per_problem(H_tl, src, dst, inl)
    times["torchlie LM (SL3)"] = (t_tl, c_tl)
    res[init_name] = rmse_per_problem(H_init, src, dst, inl)
    times[init_name] = nan
    if not args.no_opencv:
        res["OpenCV findHomography(0)"] = rmse_per_problem(H_cv, src, dst, inl)
        times["OpenCV findHomography(0)"] = (t_cv, c_cv)
    if args.ransac:
        H_rs, t_rs, c_rs = timed(opencv_ransac_loop, src, dst)
        res["OpenCV findHomography(RANSAC)"] = rmse_per_problem(H_rs, src, dst, inl)
        times["OpenCV findHomography(RANSAC)"] = (t_rs, c_rs)
    if not args.no_kornia:
        res["kornia find_homography_dlt_iterated"] = rmse_per_problem(H_k, src, dst, inl)
        times["kornia find_homography_dlt_iterated"] = (t_k, c_k)
    res["ground truth H"] = rmse_per_problem(P["H"], src, dst, inl)
    times["ground truth H"] = nan

    print(f"# Homography refinement: {B} problems x {Np} points, sigma={args.sigma} px, "
          f"outliers={args.outliers:.0%}, robust={robust}, init={args.init}, "
          f"torch threads={torch.get_num_threads()}, LM iterations run={info['iterations']}")
    print()
    print("RMSE = per-problem sqrt(mean ||H x - y||^2) against the noisy observed points"
          + (" (inliers only)" if args.outliers > 0 else "") + "; median / mean over problems.")
    print()
    print("| method | median RMSE [px] | mean RMSE [px] | wall time [s] | speed-up vs OpenCV "
          "| CPU time [s] | CPU speed-up |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    t_ref, c_ref = times.get("OpenCV findHomography(0)", nan)
    for name, r in res.items():
        med, mean = _stats(r)
        t, c = times[name]
        sp = f"{t_ref / t:.1f}x" if (t_ref == t_ref and t == t and t > 0) else ""
        cs = f"{c_ref / c:.1f}x" if (c_ref == c_ref and c == c and c > 0) else ""
        fmt = lambda x: f"{x:.3f}" if x == x else "-"
        print(f"| {name} | {med:.4f} | {mean:.4f} | {fmt(t)} | {sp} | {fmt(c)} | {cs} |")
    print(f"\n(best of {args.repeat} interleaved repeats; CPU time = process CPU time, robust to other load "
          f"on the machine; the OpenCV loop is single-threaded)")
    print()
    if args.profile:
        tot = sum(prof.t.values())
        print("Profile of the torchlie path (s, last repeat):")
        for k, v in sorted(prof.t.items(), key=lambda kv: -kv[1]):
            print(f"  {k:14s} {v:8.4f}  ({v / tot:5.1%})")
        print()
    if "OpenCV findHomography(0)" in res:
        d = (res["torchlie LM (SL3)"] - res["OpenCV findHomography(0)"]) / res["OpenCV findHomography(0)"]
        d = d[torch.isfinite(d)]
        print(f"per-problem relative RMSE difference (torchlie - OpenCV) / OpenCV: median {d.median().item():+.2e}, "
              f"max {d.max().item():+.2e}; torchlie lower or within 1e-6 on "
              f"{(d <= 1e-6).double().mean().item():.1%} of problems")
        out_extra = {"rel_rmse_diff_max": d.max().item(), "rel_rmse_diff_median": d.median().item()}
    else:
        out_extra = {}

    out = {"n_problems": B, "n_points": Np, "outliers": args.outliers, "robust": robust,
           "rmse_torchlie": _stats(res["torchlie LM (SL3)"])[0],
           "rmse_torchlie_mean": _stats(res["torchlie LM (SL3)"])[1],
           "time_torchlie_s": t_tl, "cpu_time_torchlie_s": c_tl, "threads": torch.get_num_threads(),
           "lm_iterations": info["iterations"], "lm_unconverged": info["unconverged"],
           "init": args.init, "rmse_init": _stats(res[init_name])[0],
           "rmse_gt": _stats(res["ground truth H"])[0]}
    out.update(out_extra)
    if "OpenCV findHomography(0)" in res:
        out.update(rmse_opencv=_stats(res["OpenCV findHomography(0)"])[0],
                   rmse_opencv_mean=_stats(res["OpenCV findHomography(0)"])[1], time_opencv_s=t_cv,
                   cpu_time_opencv_s=c_cv)
    if "kornia find_homography_dlt_iterated" in res:
        out.update(rmse_kornia=_stats(res["kornia find_homography_dlt_iterated"])[0],
                   rmse_kornia_mean=_stats(res["kornia find_homography_dlt_iterated"])[1], time_kornia_s=t_k,
                   cpu_time_kornia_s=c_k)
    if args.ransac:
        out.update(rmse_opencv_ransac=_stats(res["OpenCV findHomography(RANSAC)"])[0], time_opencv_ransac_s=t_rs)

    if args.plot:
        Hs = {"torchlie LM (SL3)": H_tl, init_name: H_init}
        if not args.no_opencv:
            Hs["OpenCV findHomography(0)"] = H_cv
        if not args.no_kornia:
            Hs["kornia find_homography_dlt_iterated"] = H_k
        res_true = {k: rmse_per_problem(H, src, P["dst_true"], inl) for k, H in Hs.items()}
        make_plot(args.plot, {k: res[k] for k in Hs}, res_true, args.outliers,
                  f"{B} homographies x {Np} points, sigma = {args.sigma} px, outliers {args.outliers:.0%}, "
                  f"init {args.init}")
        print(f"saved {args.plot}")

    if args.photometric:
        ph = run_photometric(args, gen)
        print(f"\n# Photometric alignment ({args.photo_method.upper()} on SL3, {args.n_patches} patches "
              f"{args.patch}x{args.patch}, corner perturbation {args.photo_perturb} px)\n")
        print("| | median corner error [px] | mean corner error [px] |")
        print("|---|---:|---:|")
        print(f"| before | {ph['corner_err_before_px']:.3f} | {ph['corner_err_before_mean_px']:.3f} |")
        print(f"| after  | {ph['corner_err_after_px']:.3f} | {ph['corner_err_after_mean_px']:.3f} |")
        print(f"\nconverged (< 0.5 px): {ph['photo_converged_frac']:.1%}, {ph['photo_iterations']} iterations, "
              f"time {ph['photo_time_s']:.3f} s; "
              f"autograd gradient cosine vs analytic: via SL3.exp+warp_perspective "
              f"{ph['photo_grad_cos_exp_vs_analytic']:.4f}, via SL3.act+grid_sample "
              f"{ph['photo_grad_cos_act_vs_analytic']:.4f}")
        out.update(ph)

    if args.json:
        clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()}
        print(json.dumps(clean))
    return out


if __name__ == "__main__":
    main()
