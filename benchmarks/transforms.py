"""The torch.func transforms and forward-mode AD on CPU: the group functions (the transform path of
torchlie/_transforms.py: C++ forward ops and tangent formulas) against the same function written
with torchlie.reference's torch ops, in one process, interleaved.

    python benchmarks/transforms.py [--batch 1 4096] [--repeat 20] [--json out.json]

f(v) = SE3.log(Y SE3.exp(v)), float64; each figure is the best of --repeat calls in ms.
"""
from __future__ import annotations

import argparse
import json
import time

import torch
from torch.autograd import forward_ad

import torchlie

G = torchlie.SE3
REF = torchlie.reference


def best_ms(fn, repeat):
    fn()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def cases(f, v, t):
    def dual():
        with forward_ad.dual_level():
            return forward_ad.unpack_dual(f(forward_ad.make_dual(v, t))).tangent

    return {
        "jvp": lambda: torch.func.jvp(f, (v,), (t,)),
        "forward_ad": dual,
        "vmap(jacfwd)": lambda: torch.func.vmap(torch.func.jacfwd(f))(v),
        "vmap(jacrev)": lambda: torch.func.vmap(torch.func.jacrev(f))(v),
        "grad": lambda: torch.func.grad(lambda x: f(x).square().sum())(v),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, nargs="+", default=[1, 4096])
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--json")
    args = ap.parse_args()
    gen = torch.Generator().manual_seed(0)
    Y = G.exp(0.5 * torch.randn(6, generator=gen, dtype=torch.float64))
    g = G.info

    def f(x):
        return G.log(G.compose(Y, G.exp(x)))

    def f_ref(x):
        return REF.log(g, REF.compose(g, Y, REF.exp(g, x)))

    rows = []
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; best of {args.repeat}, ms")
    print(f"{'B':>6} {'transform':<14} {'torchlie':>10} {'reference':>10} {'speed-up':>9}")
    for B in args.batch:
        v = 0.5 * torch.randn(B, 6, generator=gen, dtype=torch.float64)
        t = torch.randn(B, 6, generator=gen, dtype=torch.float64)
        ours, theirs = cases(f, v, t), cases(f_ref, v, t)
        for name in ours:
            a = best_ms(ours[name], args.repeat)
            b = best_ms(theirs[name], args.repeat)
            rows.append({"batch": B, "transform": name, "torchlie_ms": a, "reference_ms": b})
            print(f"{B:>6} {name:<14} {a:>10.3f} {b:>10.3f} {b / a:>8.1f}x")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
