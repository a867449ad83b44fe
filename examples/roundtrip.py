#!/usr/bin/env python
"""exp/log round trip over a large batch for every torchlie group.

For each group G in SO2, SE2, Sim2, Aff2, SL3, SO3, SE3, Sim3:

* tangents v (batch, k): 90% Gaussian with std ``--scale`` (0.5: rotation angles stay well
  inside the principal branch), 10% scaled down by 1e-9 ... 1e-2 to exercise the small-angle
  branches; X = G.exp(v), v' = G.log(X); reports max |v' - v| (absolute, and relative to
  max(1, |v|));
* random elements X = G.random(batch): reports max |G.exp(G.log(X)) - X| / max(1, |X|);
* wall time of exp and log over the batch (best of ``--repeat``) and throughput.

    python examples/roundtrip.py                  # 2e5 elements per group, float64
    python examples/roundtrip.py --batch 100000 --dtype float32 --json
"""
from __future__ import annotations

import argparse
import json
import time

import torch

import torchlie

NAMES = ["SO2", "SE2", "Sim2", "Aff2", "SL3", "SO3", "SE3", "Sim3"]


def best_time(fn, repeat):
    out, best = None, float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return out, best


def tangents(G, batch, scale, gen, dtype):
    v = scale * torch.randn(batch, G.dof, generator=gen, dtype=torch.float64)
    small = torch.rand(batch, generator=gen) < 0.1
    mag = 10.0 ** (-9 + 7 * torch.rand(batch, generator=gen, dtype=torch.float64))
    v = torch.where(small[:, None], v * mag[:, None], v)
    return v.to(dtype)


def run_group(name, batch, scale, repeat, gen, dtype):
    G = getattr(torchlie, name)
    v = tangents(G, batch, scale, gen, dtype)
    G.exp(v[:16])
    G.log(G.exp(v[:16]))                           # warm-up
    X, t_exp = best_time(lambda: G.exp(v), repeat)
    v2, t_log = best_time(lambda: G.log(X), repeat)
    dv = (v2.double() - v.double()).abs()
    err_abs = dv.max().item()
    err_rel = (dv / v.double().abs().clamp_min(1.0)).max().item()
    Xr = G.random(batch, generator=gen, dtype=dtype)
    X2 = G.exp(G.log(Xr))
    err_mat = ((X2.double() - Xr.double()).abs().amax((-1, -2))
               / Xr.double().abs().amax((-1, -2)).clamp_min(1.0)).max().item()
    n_bad = int((~torch.isfinite(v2)).any(-1).sum() + (~torch.isfinite(X2)).flatten(1).any(-1).sum())
    return {"group": name, "batch": batch, "exp_ms": 1e3 * t_exp, "log_ms": 1e3 * t_log,
            "exp_Mps": batch / t_exp / 1e6, "log_Mps": batch / t_log / 1e6,
            "max_err_tangent": err_abs, "max_rel_err_tangent": err_rel, "max_rel_err_exp_log_random": err_mat,
            "non_finite": n_bad}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=200_000, help="elements per group (1e6 takes ~30 s here)")
    ap.add_argument("--dtype", choices=["float64", "float32"], default="float64")
    ap.add_argument("--scale", type=float, default=0.5, help="std of the tangent components")
    ap.add_argument("--repeat", type=int, default=2, help="timing repeats (best is reported)")
    ap.add_argument("--groups", default=",".join(NAMES), help="comma-separated subset")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (0: torch default)")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    gen = torch.Generator().manual_seed(args.seed)
    names = [n for n in args.groups.split(",") if n]
    rows = []
    t0 = time.perf_counter()
    for name in names:
        rows.append(run_group(name, args.batch, args.scale, args.repeat, gen, dtype))
    total = time.perf_counter() - t0
    print(f"# exp/log round trip, batch {args.batch:,} per group, {args.dtype}, "
          f"torch threads {torch.get_num_threads()}\n")
    print("| group | exp [ms] | log [ms] | exp [M/s] | log [M/s] | max abs err log(exp v) - v "
          "| max rel err | max rel err exp(log X) - X |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['group']} | {r['exp_ms']:.1f} | {r['log_ms']:.1f} | {r['exp_Mps']:.2f} | {r['log_Mps']:.2f} | "
              f"{r['max_err_tangent']:.2e} | {r['max_rel_err_tangent']:.2e} | "
              f"{r['max_rel_err_exp_log_random']:.2e} |" + (f" ({r['non_finite']} non-finite!)" if r["non_finite"] else ""))
    print(f"\ntotal {total:.1f} s")
    if args.json:
        print(json.dumps({"batch": args.batch, "dtype": args.dtype, "total_s": total,
                          "groups": {r["group"]: r for r in rows}}))


if __name__ == "__main__":
    main()
