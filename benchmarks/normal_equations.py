"""Forward + backward of the fused normal equations against autograd of the composed path.

    python benchmarks/normal_equations.py [--problems 4096] [--points 64] [--repeat 7]

For act_normal_equations (SE3, SL3) and project_normal_equations (SE3), float64: the time of one
forward and first-order backward through the fused C++ ops (the public function with gradients
required) and through the same sums composed of act / act_jacobian and torch ops, the two
alternated in one process; the median of the repeats and their ratio.
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch

import torchlie


def _act_problem(G, B, P, gen):
    X = G.exp(0.3 * torch.randn(B, G.dof, generator=gen, dtype=torch.float64))
    p = torch.randn(B, P, G.point_dim, generator=gen, dtype=torch.float64)
    target = G.act(X.unsqueeze(-3), p) + 0.01 * torch.randn(p.shape, generator=gen, dtype=torch.float64)
    weight = torch.rand(B, P, generator=gen, dtype=torch.float64) + 0.5
    return X, p, target, weight


def _project_problem(G, B, P, gen):
    X = G.exp(0.1 * torch.randn(B, G.dof, generator=gen, dtype=torch.float64))
    p = torch.randn(B, P, 3, generator=gen, dtype=torch.float64)
    p[..., 2] += 6
    K = torch.tensor([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]], dtype=torch.float64).expand(B, 3, 3)
    uv = 60 * p[..., :2] / p[..., 2:] + 300 + torch.randn(B, P, 2, generator=gen, dtype=torch.float64)
    weight = torch.rand(B, P, generator=gen, dtype=torch.float64) + 0.5
    return X, p, uv, K.contiguous(), weight


def _time(fn, inputs, gradients):
    args = [t.clone().requires_grad_() for t in inputs]
    t0 = time.perf_counter()
    out = fn(*args)
    torch.autograd.grad(out[:3], args, gradients)
    return time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", type=int, default=4096)
    ap.add_argument("--points", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    B, P = args.problems, args.points
    gen = torch.Generator().manual_seed(0)
    cases = []
    for name in ("SE3", "SL3"):
        G = getattr(torchlie, name)
        cases.append((f"{name}.act_normal_equations", G.act_normal_equations, G._act_normal_equations_composed,
                      _act_problem(G, B, P, gen), G.dof))
    G = torchlie.SE3
    cases.append(("SE3.project_normal_equations", G.project_normal_equations, G._project_normal_equations_composed,
                  _project_problem(G, B, P, gen), G.dof))
    print(f"{B} problems x {P} points, float64, {torch.get_num_threads()} threads; forward + backward, "
          f"median of {args.repeat}")
    print(f"{'op':32s} {'fused ms':>9s} {'composed ms':>12s} {'speed-up':>9s}")
    for label, fused, composed, inputs, k in cases:
        gradients = (torch.randn(B, k, k, generator=gen, dtype=torch.float64),
                     torch.randn(B, k, generator=gen, dtype=torch.float64),
                     torch.randn(B, generator=gen, dtype=torch.float64))
        times = {"fused": [], "composed": []}
        for _ in range(args.repeat + 1):  # the first round warms both up and is dropped
            for which, fn in (("fused", fused), ("composed", composed)):
                times[which].append(_time(fn, inputs, gradients))
        f, c = (statistics.median(times[w][1:]) * 1e3 for w in ("fused", "composed"))
        print(f"{label:32s} {f:9.1f} {c:12.1f} {c / f:8.1f}x")


if __name__ == "__main__":
    main()
