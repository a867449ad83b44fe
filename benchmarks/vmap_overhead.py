#!/usr/bin/env python
r"""What torch.func.vmap adds to a torchlie op, next to what it adds to ops with no Python of ours.

    python benchmarks/vmap_overhead.py              # B = 4096, float64
    python benchmarks/vmap_overhead.py --batch 4    # the fixed cost, with almost no arithmetic

Every row is the minimum over --repeats samples of the mean wall time of --inner calls; the
rows are sampled in turn (round robin) in one process, so a load on the machine reaches all of
them alike. Columns: the direct call, the same call under vmap (the vmapped dimension 0 of the
same tensors), their ratio and their difference (the overhead, in microseconds).

Rows:
  * SE3.exp, SE3.compose (both operands vmapped, and the second one unbatched): the group
    functions (router, then the registered op and its FuncTorchBatched kernel, torchlie/_ops.py);
  * torch.ops.torchlie.se3_exp: the registered op itself;
  * floor, custom_op + register_vmap: a custom op (torch.library.custom_op) returning a clone of
    its input, whose register_vmap rule only calls it on the unwrapped tensor;
  * floor, torch.sin: a torch op with a C++ batching rule, on a tensor of the same bytes;
  * floor, vmap(lambda x: x): torch.func.vmap's own cost (wrapping the input, unwrapping the
    output) with no op inside.
"""
from __future__ import annotations

import argparse
import time

import torch

import torchlie


@torch.library.custom_op("torchlie_bench::clone", mutates_args=())
def _clone(x: torch.Tensor) -> torch.Tensor:
    return x.clone()


@_clone.register_fake
def _(x):
    return torch.empty_like(x)


def _clone_vmap(info, in_dims, x):
    return _clone(x.movedim(in_dims[0], 0)), 0


torch.library.register_vmap("torchlie_bench::clone", _clone_vmap)


def _rows(B, dtype):
    g = torch.Generator().manual_seed(0)
    v = 0.5 * torch.randn(B, 6, generator=g, dtype=dtype)
    X = torchlie.SE3.exp(v)
    Y = torchlie.SE3.exp(0.5 * torch.randn(B, 6, generator=g, dtype=dtype))
    x = torch.randn(B, 6, generator=g, dtype=dtype)
    vmap = torch.func.vmap
    SE3, raw = torchlie.SE3, torch.ops.torchlie.se3_exp.default
    return [
        ("SE3.exp", lambda: SE3.exp(v), lambda f=vmap(SE3.exp): f(v)),
        ("SE3.compose", lambda: SE3.compose(X, Y), lambda f=vmap(SE3.compose): f(X, Y)),
        ("SE3.compose, in_dims=(0, None)", lambda: SE3.compose(X, Y[0]),
         lambda f=vmap(SE3.compose, in_dims=(0, None)): f(X, Y[0])),
        ("torch.ops.torchlie.se3_exp", lambda: raw(v), lambda f=vmap(raw): f(v)),
        ("floor: custom_op + register_vmap", lambda: _clone(x), lambda f=vmap(_clone): f(x)),
        ("floor: torch.sin", lambda: torch.sin(x), lambda f=vmap(torch.sin): f(x)),
        ("floor: vmap(lambda x: x)", lambda: x, lambda f=vmap(lambda t: t): f(x)),
    ]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--dtype", choices=["float32", "float64"], default="float64")
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--inner", type=int, default=10)
    args = ap.parse_args()
    rows = _rows(args.batch, getattr(torch, args.dtype))
    fns = [f for _, direct, vmapped in rows for f in (direct, vmapped)]
    best = [float("inf")] * len(fns)
    for f in fns:  # warm-up
        for _ in range(20):
            f()
    for _ in range(args.repeats):
        for i, f in enumerate(fns):
            t = time.perf_counter()
            for _ in range(args.inner):
                f()
            best[i] = min(best[i], (time.perf_counter() - t) / args.inner)
    print(f"B = {args.batch}, {args.dtype}, torch {torch.__version__}, {torch.get_num_threads()} threads; "
          f"min over {args.repeats} samples of {args.inner} calls")
    print(f"{'':34s} {'direct us':>10s} {'vmap us':>10s} {'ratio':>7s} {'overhead us':>12s}")
    for j, (name, _, _) in enumerate(rows):
        d, m = best[2 * j] * 1e6, best[2 * j + 1] * 1e6
        ratio = f"{m / d:7.2f}" if d >= 1 else f"{'--':>7s}"
        print(f"{name:34s} {d:10.1f} {m:10.1f} {ratio} {m - d:12.1f}")


if __name__ == "__main__":
    main()
