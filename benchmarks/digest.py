"""Bit-level record of every op's outputs, for checking that a change to the kernels keeps the
numbers.

    python benchmarks/digest.py --save before.pt          # with one build installed
    python benchmarks/digest.py --compare before.pt       # with another

For every group, every registered forward op and its first-order backward (the C++ backward op)
and the create_graph backward (the reference formulas), in float64, float32, float16 and
bfloat16, on fixed inputs (random elements, the curated hard tangents of the test suite, a
broadcast operand and a NaN element), the outputs are stored; ``--compare`` reports every output
that is not bit-identical with its largest difference in units in the last place.
"""
from __future__ import annotations

import argparse
import math
import sys

import torch

import torchlie

DTYPES = (torch.float64, torch.float32, torch.float16, torch.bfloat16)


def _tangents(G, dtype, B=67, seed=0):
    g = torch.Generator().manual_seed(seed + 13 * G.dof)
    v = 0.7 * torch.randn(B, G.dof, generator=g, dtype=torch.float64)
    v[0] = 0
    v[1] *= 1e-9
    v[2] *= 1e-4
    v[3] *= 4.0
    v[5, 0] = float("nan")
    return v.to(dtype)


def _points(G, dtype, B, homogeneous=False, seed=1):
    g = torch.Generator().manual_seed(seed)
    m = G.matrix_size if homogeneous else G.point_dim
    return (0.3 * torch.randn(B, m, generator=g, dtype=torch.float64)).to(dtype)


def _outputs(G, dtype):
    """name -> tensor of every op output (and gradient) for group G at dtype."""
    out = {}
    v = _tangents(G, dtype)
    B = v.shape[0]
    # inputs independent of the build under test: torch's matrix_exp of hat(v)
    X = torch.linalg.matrix_exp(G.hat(_tangents(G, torch.float64, seed=5).nan_to_num())).to(dtype)
    Y = torch.linalg.matrix_exp(G.hat(_tangents(G, torch.float64, seed=7).nan_to_num())).to(dtype)
    p = _points(G, dtype, B)
    ph = _points(G, dtype, B, homogeneous=True, seed=3)
    a = _tangents(G, dtype, seed=11).nan_to_num()
    cases = [
        ("exp", G.exp, (v,)),
        ("log", G.log, (X,)),
        ("inv", G.inv, (X,)),
        ("adjoint", G.adjoint, (X,)),
        ("compose", G.compose, (X, Y)),
        ("compose_bcast", G.compose, (X[:1], Y)),
        ("act", G.act, (X, p)),
        ("act_hom", G.act, (X, ph)),
        ("act_bcast", G.act, (X[:, None], p[None, :5])),
        ("act_jacobian", G.act_jacobian, (X, p)),
        ("act_jacobian_hom", G.act_jacobian, (X, ph)),
        ("adjoint_apply", G.adjoint_apply, (X, a)),
        ("adjoint_transpose_apply", G.adjoint_transpose_apply, (X, a)),
        ("jl", G.jl, (v,)),
        ("jr", G.jr, (v,)),
        ("jl_inv", G.jl_inv, (v,)),
        ("jr_inv", G.jr_inv, (v,)),
    ]
    for name, fn, args in cases:
        with torch.no_grad():
            out[name] = fn(*args)
        # first-order backward (C++ backward op) and the create_graph backward (reference formulas)
        ins = [t.detach().clone().requires_grad_(True) for t in args]
        y = fn(*ins)
        gy = torch.linspace(-1, 1, y.numel(), dtype=torch.float64).reshape(y.shape).to(dtype)
        grads = torch.autograd.grad(y, ins, gy, allow_unused=True)
        for i, gr in enumerate(grads):
            if gr is not None:
                out[f"{name}.grad{i}"] = gr
        if dtype == torch.float64:
            ins = [t.detach().clone().requires_grad_(True) for t in args]
            y = fn(*ins)
            grads = torch.autograd.grad(y, ins, gy, create_graph=True, allow_unused=True)
            for i, gr in enumerate(grads):
                if gr is not None:
                    out[f"{name}.grad{i}.create_graph"] = gr.detach()
    if dtype in (torch.float32, torch.float64):
        P = 9
        Xn = X[:8]
        pn = _points(G, dtype, 8 * P, seed=17).reshape(8, P, -1)
        tn = pn + 0.01
        wn = torch.linspace(0.5, 1.5, 8 * P, dtype=dtype).reshape(8, P)
        with torch.no_grad():
            for i, t in enumerate(G.act_normal_equations(Xn, pn, tn, wn)):
                out[f"act_normal_equations.{i}"] = t
            # a pinhole camera looking down the last axis: most points in front, some behind
            d = pn.shape[-1]
            pc = pn.clone()
            pc[..., -1] += 2
            K = torch.eye(d, dtype=dtype) * 300
            K[-1, -1] = 1
            K[:-1, -1] = 20
            uv = 300 * pn[..., :-1] + 3
            for i, t in enumerate(G.project_normal_equations(Xn, pc, uv, K, wn, return_count=True)):
                out[f"project_normal_equations.{i}"] = t
    return out


def collect():
    res = {}
    for G in torchlie.ALL_GROUPS:
        for dt in DTYPES:
            for name, t in _outputs(G, dt).items():
                res[f"{G.name}/{str(dt)[6:]}/{name}"] = t.detach().clone()
    return res


def _ulp_diff(a, b):
    if a.shape != b.shape or a.dtype != b.dtype:
        return math.inf
    a64, b64 = a.double(), b.double()
    both_nan = torch.isnan(a64) & torch.isnan(b64)
    same = (a64 == b64) | both_nan
    if bool(same.all()):
        return 0.0
    eps = torch.finfo(a.dtype).eps
    scale = torch.maximum(a64.abs(), b64.abs()).clamp_min(torch.finfo(a.dtype).tiny)
    d = ((a64 - b64).abs() / (scale * eps))
    d = torch.where(same, torch.zeros_like(d), d)
    d = torch.where(torch.isnan(d), torch.full_like(d, math.inf), d)
    return float(d.max())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--save")
    ap.add_argument("--compare")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    res = collect()
    if args.save:
        torch.save(res, args.save)
        print(f"{len(res)} outputs saved to {args.save}")
    if args.compare:
        old = torch.load(args.compare)
        missing = sorted(set(old) ^ set(res))
        diffs = []
        for k in sorted(set(old) & set(res)):
            a, b = old[k], res[k]
            identical = a.shape == b.shape and a.dtype == b.dtype and torch.equal(
                a.view(torch.uint8) if a.numel() else a, b.view(torch.uint8) if b.numel() else b)
            if not identical:
                diffs.append((k, _ulp_diff(a, b)))
        n = len(set(old) & set(res))
        print(f"{n} outputs compared: {n - len(diffs)} bit-identical, {len(diffs)} differ")
        for k, d in diffs:
            print(f"  {k}: max {d:.3g} ulp")
        for k in missing:
            print(f"  only in one run: {k}")
        return 1 if (diffs or missing) else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
