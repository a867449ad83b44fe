#!/usr/bin/env python
"""Check a small bundle-adjustment residual layer with torchlie.testing.

The layer (synthetic data, no downloads): camera poses T_i (SE3, world to camera), 3-D points P_j
and a pinhole camera K give reprojection residuals r_ij = proj(K act(T_i, P_j)) - uv_ij, plus a
pose-prior residual log(T_prior_i^-1 T_i) per camera. The script

* runs torchlie.testing.gradcheck and gradgradcheck with the poses perturbed along SE3
  (T = exp(delta) T0) and the points as ordinary tensors: both pass;
* shows that plain torch.autograd.gradcheck on the 4 x 4 matrices (all 16 entries perturbed,
  off the group, where the log formula does not hold) reports a mismatch for the same,
  correct layer;
* compares the layer's tangent Jacobian (torchlie.testing.analytic_jacobian) with the
  hand-derived one a Gauss-Newton solver uses, d proj / d q . SE3.act_jacobian(T, P);
* checks a deliberately broken layer (a custom autograd.Function whose backward uses the
  transposed rotation for the points' gradient): gradcheck fails and names the argument.

    python examples/gradcheck_layer.py
    python examples/gradcheck_layer.py --cameras 3 --points 5 --seed 1 --json
"""
from __future__ import annotations

import argparse
import json

import torch
from torch.autograd.gradcheck import GradcheckError

import torchlie
import torchlie.testing as tlt

SE3 = torchlie.SE3
F64 = torch.float64


def make_problem(cameras, points, seed):
    """Poses around a point cloud in front of the cameras, the observations (with pixel noise)
    and priors near the poses, all float64."""
    g = torch.Generator().manual_seed(seed)
    P = torch.randn(points, 3, generator=g, dtype=F64) * torch.tensor([1.0, 1.0, 0.5], dtype=F64)
    P[:, 2] += 6.0
    T = SE3.exp(torch.cat([0.3 * torch.randn(cameras, 3, generator=g, dtype=F64),
                           0.1 * torch.randn(cameras, 3, generator=g, dtype=F64)], -1))
    K = torch.tensor([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]], dtype=F64)
    uv = project(K, SE3.act(T[:, None], P[None])) + torch.randn(cameras, points, 2, generator=g, dtype=F64)
    T_prior = SE3.compose(SE3.exp(0.02 * torch.randn(cameras, 6, generator=g, dtype=F64)), T)
    return T, P, K, uv, T_prior


def project(K, q):
    """Pixel coordinates of camera-frame points q (..., 3)."""
    x = q @ K.mT
    return x[..., :2] / x[..., 2:]


def residuals(T, P, K, uv, T_prior, prior_weight=10.0):
    """(reprojection residuals (C, N, 2), pose-prior residuals (C, 6)) of poses T (C, 4, 4) and
    points P (N, 3)."""
    r = project(K, SE3.act(T[:, None], P[None])) - uv
    prior = prior_weight * SE3.log(SE3.compose(SE3.inv(T_prior), T))
    return r, prior


def hand_jacobian(T, P, K):
    """d r_ij / d delta_i for T_i = exp(delta_i) T0_i: d proj / d q (2 x 3) . act_jacobian (3 x 6)."""
    q = SE3.act(T[:, None], P[None])  # (C, N, 3)
    x = q @ K.mT
    z = x[..., 2]
    dproj_dx = torch.zeros(q.shape[:-1] + (2, 3), dtype=F64)
    dproj_dx[..., 0, 0] = 1 / z
    dproj_dx[..., 1, 1] = 1 / z
    dproj_dx[..., 0, 2] = -x[..., 0] / z ** 2
    dproj_dx[..., 1, 2] = -x[..., 1] / z ** 2
    return dproj_dx @ K @ SE3.act_jacobian(T[:, None], P[None])  # (C, N, 2, 6)


class BrokenReprojection(torch.autograd.Function):
    """SE3.act with a hand-written backward whose points' gradient uses R instead of R^T."""

    @staticmethod
    def forward(ctx, T, P):
        ctx.save_for_backward(T, P)
        return SE3.act(T, P)

    @staticmethod
    def backward(ctx, g):
        T, P = ctx.saved_tensors
        with torch.enable_grad():
            Td = T.detach().requires_grad_()
            (gT,) = torch.autograd.grad(SE3.act(Td, P.detach()), Td, g)
        gP = (T[..., :3, :3] @ g[..., None])[..., 0]  # should be R^T g
        return gT, gP


def run(cameras, points, seed):
    T, P, K, uv, T_prior = make_problem(cameras, points, seed)
    Pg = P.clone().requires_grad_()

    def layer(T, P):
        return residuals(T, P, K, uv, T_prior)

    out = {"cameras": cameras, "points": points}
    out["gradcheck"] = tlt.gradcheck(layer, (T, Pg), groups={0: SE3})
    out["gradgradcheck"] = tlt.gradgradcheck(layer, (T, Pg), groups={0: SE3})
    out["gradcheck_right"] = tlt.gradcheck(layer, (T, Pg), groups={0: SE3}, side="right")
    out["plain_gradcheck_on_matrix"] = torch.autograd.gradcheck(
        layer, (T.clone().requires_grad_(), Pg), raise_exception=False)

    # the tangent Jacobian of the reprojection residuals of camera i w.r.t. its own pose
    J = tlt.analytic_jacobian(lambda Tc: residuals(Tc, P, K, uv, T_prior)[0], T, SE3)  # (C, N*2, 6)
    Jn = tlt.numerical_jacobian(lambda Tc: residuals(Tc, P, K, uv, T_prior)[0], T, SE3)
    H = hand_jacobian(T, P, K).reshape(cameras, points * 2, 6)
    scale = float(H.abs().max())
    out["jacobian_max_rel_err_analytic"] = float((J - H).abs().max()) / scale
    out["jacobian_max_rel_err_numerical"] = float((Jn - H).abs().max()) / scale

    def broken(T, P):
        return project(K, BrokenReprojection.apply(T[:, None], P[None].expand(T.shape[0], -1, -1))) - uv

    try:
        tlt.gradcheck(broken, (T, Pg), groups={0: SE3})
        out["broken_layer_caught"] = False
        out["broken_message"] = ""
    except GradcheckError as e:
        out["broken_layer_caught"] = True
        out["broken_message"] = str(e)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cameras", type=int, default=2)
    ap.add_argument("--points", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print one JSON line with the results last")
    args = ap.parse_args()
    torch.set_num_threads(1)  # tiny tensors
    out = run(args.cameras, args.points, args.seed)
    print(f"BA residual layer: {out['cameras']} cameras, {out['points']} points")
    print(f"  torchlie.testing.gradcheck (poses along SE3, left):  {out['gradcheck']}")
    print(f"  torchlie.testing.gradcheck (right perturbation):     {out['gradcheck_right']}")
    print(f"  torchlie.testing.gradgradcheck:                      {out['gradgradcheck']}")
    print(f"  plain torch.autograd.gradcheck on the 4x4 matrices:  {out['plain_gradcheck_on_matrix']}"
          "  (perturbs entries off the group)")
    print(f"  tangent Jacobian vs d proj/dq . act_jacobian:        analytic {out['jacobian_max_rel_err_analytic']:.1e}, "
          f"numerical {out['jacobian_max_rel_err_numerical']:.1e} (max rel. error)")
    print(f"  broken layer caught: {out['broken_layer_caught']}")
    if out["broken_message"]:
        print(f"    {out['broken_message']}")
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
