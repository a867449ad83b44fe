#!/usr/bin/env python
"""A learned visual-odometry layer: a differentiable SE(3) Gauss-Newton solver with
learned per-correspondence confidence weights, trained end to end.

Each sample is a set of 3D-3D correspondences (p_i in frame A, q_i in frame B, as from
a stereo or RGB-D front end) between two frames related by an unknown pose T_gt
(q_i ~ T_gt p_i).  A fraction of the correspondences are outliers, of two kinds:

* mismatches -- q_i is an unrelated scene point (descriptor similarity tends to be low);
* moving-object points -- correctly matched (high descriptor similarity) but rigidly
  moving with an independent motion, so they are *coherent*: a robust kernel cannot
  tell them apart from the static scene by their residuals alone.

Every correspondence comes with a feature vector (descriptor similarity, a noisy
"dynamic object" segmentation score and six nuisance channels).  A small MLP maps
features to weights w_i, and the layer runs K unrolled, weighted Gauss-Newton steps
on SE(3), starting from the identity:

    r_i = act(T, p_i) - q_i                       torchlie.SE3.act (the weights' input)
    J_i = d act(exp(delta) T, p_i)/d delta
    H, g = sum_i w_i J_i^T J_i, sum_i w_i J_i^T r_i  torchlie.SE3.act_normal_equations
    (H + mu I) delta = -g                          torchlie.solve_spd (Cholesky)
    T  <-  exp(delta) T                            torchlie.SE3.retract

The normal equations are one fused pass over the points (no (B,N,3,6) Jacobian), and so are
their backward and the Cholesky solve's.  The loss on the final pose is back-propagated through
all K solver steps (through act, the normal equations, the 6x6 solves and retract) into the MLP.  On held-out data the
pose error of the learned-weight solver is compared with the same solver with unit
weights (and, for reference, with a hand-tuned Cauchy IRLS).  If pypose (or kornia)
is importable, the same layer is built on it and its training step is timed.

    python examples/vo_layer.py
    python examples/vo_layer.py --steps 150 --json
"""
from __future__ import annotations

import argparse
import json
import math
import time

import torch

import torchlie

SE3 = torchlie.SE3
FEAT_DIM = 8


# --------------------------------------------------------------------------------------
# Synthetic correspondences
# --------------------------------------------------------------------------------------
def _rodrigues(w):
    th = w.norm(dim=-1, keepdim=True).unsqueeze(-1).clamp_min(1e-12)
    z = torch.zeros_like(w[..., 0])
    K = torch.stack([z, -w[..., 2], w[..., 1], w[..., 2], z, -w[..., 0], -w[..., 1], w[..., 0], z],
                    -1).reshape(*w.shape[:-1], 3, 3)
    I = torch.eye(3, dtype=w.dtype).expand_as(K)
    return I + torch.sin(th) / th * K + (1 - torch.cos(th)) / th ** 2 * (K @ K)


def _rand_rot(B, max_deg, gen, dtype):
    axis = torch.randn(B, 3, generator=gen, dtype=dtype)
    axis = axis / axis.norm(dim=-1, keepdim=True)
    ang = math.radians(max_deg) * torch.rand(B, 1, generator=gen, dtype=dtype)
    return _rodrigues(axis * ang)


def _rand_trans(B, max_norm, gen, dtype):
    d = torch.randn(B, 3, generator=gen, dtype=dtype)
    d = d / d.norm(dim=-1, keepdim=True)
    return d * max_norm * torch.rand(B, 1, generator=gen, dtype=dtype)


def make_batch(B, N, gen, dtype=torch.float32, sigma=0.02, outlier_range=(0.3, 0.6), dyn_share=0.5):
    """B samples of N correspondences. Returns p, q (B,N,3), feats (B,N,8), T_gt (B,4,4), inlier (B,N)."""
    u = lambda *s: torch.rand(*s, generator=gen, dtype=dtype)
    n = lambda *s: torch.randn(*s, generator=gen, dtype=dtype)
    p = torch.stack([4 * u(B, N) - 2, 3 * u(B, N) - 1.5, 2 + 6 * u(B, N)], -1)
    R = _rand_rot(B, 20.0, gen, dtype)
    t = _rand_trans(B, 0.6, gen, dtype)
    q = p @ R.transpose(-1, -2) + t[:, None] + sigma * n(B, N, 3)
    # outliers: a random fraction per sample, split into mismatches and a moving object
    frac = outlier_range[0] + (outlier_range[1] - outlier_range[0]) * u(B, 1)
    is_out = u(B, N) < frac
    is_dyn = is_out & (u(B, N) < dyn_share)
    is_mis = is_out & ~is_dyn
    # moving object: an extra rigid motion (up to 8 deg, 0.1-0.4 m) of the points it covers
    Ro = _rand_rot(B, 8.0, gen, dtype)
    to = _rand_trans(B, 0.3, gen, dtype) + 0.1 * torch.nn.functional.normalize(n(B, 3), dim=-1)
    q_dyn = (p @ Ro.transpose(-1, -2) + to[:, None]) @ R.transpose(-1, -2) + t[:, None] + sigma * n(B, N, 3)
    # mismatch: an unrelated point of the scene, seen in frame B
    p_other = torch.stack([4 * u(B, N) - 2, 3 * u(B, N) - 1.5, 2 + 6 * u(B, N)], -1)
    q_mis = p_other @ R.transpose(-1, -2) + t[:, None]
    q = torch.where(is_dyn[..., None], q_dyn, torch.where(is_mis[..., None], q_mis, q))
    # features: descriptor similarity (mismatches lower, overlapping), segmentation score (moving higher,
    # overlapping), six nuisance channels
    sim = torch.where(is_mis, 0.55 + 0.15 * n(B, N), 0.75 + 0.12 * n(B, N))
    seg = torch.where(is_dyn, 0.65 + 0.2 * n(B, N), 0.35 + 0.2 * n(B, N))
    feats = torch.cat([sim[..., None], seg[..., None], n(B, N, FEAT_DIM - 2)], -1)
    T = torch.zeros(B, 4, 4, dtype=dtype)
    T[:, :3, :3] = R
    T[:, :3, 3] = t
    T[:, 3, 3] = 1
    return p, q, feats, T, ~is_out


# --------------------------------------------------------------------------------------
# The layer
# --------------------------------------------------------------------------------------
class WeightNet(torch.nn.Module):
    """Per-correspondence confidence from features and the current residual (a learned IRLS kernel).

    Input per correspondence and GN step k: the features, log ||r_i||^2, log(||r_i||^2 / median_j ||r_j||^2)
    and a one-hot of k; output w_i in (0, 1).
    """

    def __init__(self, gn_steps=4, hidden=64):
        super().__init__()
        self.gn_steps = gn_steps
        self.net = torch.nn.Sequential(
            torch.nn.Linear(FEAT_DIM + 2 + gn_steps, hidden), torch.nn.ReLU(),
            torch.nn.Linear(hidden, hidden), torch.nn.ReLU(),
            torch.nn.Linear(hidden, 1))

    def forward(self, f, e2, k):
        le = torch.log(e2 + 1e-6)
        rel = le - le.median(dim=-1, keepdim=True).values
        onehot = torch.zeros(*f.shape[:-1], self.gn_steps, dtype=f.dtype)
        onehot[..., min(k, self.gn_steps - 1)] = 1
        x = torch.cat([f, 0.2 * le[..., None], 0.2 * rel[..., None], onehot], -1)
        return torch.sigmoid(self.net(x)[..., 0])


def gn_solve_se3(p, q, weight_fn, steps=4, mu=1e-4, T0=None):
    """K unrolled weighted Gauss-Newton steps on SE(3) (left update exp(delta) T), differentiable.

    p, q (B,N,3); weight_fn(k, e2) -> w (B,N) >= 0 gives the weights of step k from the squared
    residual norms e2 (B,N) at the current estimate (ignore e2 for fixed weights).
    Returns T (B,4,4) with act(T, p) ~ q.
    """
    B, N = p.shape[:2]
    T = SE3.identity(B, dtype=p.dtype) if T0 is None else T0
    damping = torch.full((6,), mu * N, dtype=p.dtype)
    for k in range(steps):
        r = SE3.act(T[:, None], p) - q                                # (B,N,3)
        w = weight_fn(k, (r * r).sum(-1))
        w = w / w.mean(-1, keepdim=True).clamp_min(1e-8)            # only relative weights matter
        H, g, _ = SE3.act_normal_equations(T, p, q, w)                # (B,6,6), (B,6)
        delta = -torchlie.solve_spd(H, g, damping)[0]                 # (H + mu N I)^-1 g
        T = SE3.retract(T, delta)
    return T


def ones_fn(p):
    return lambda k, e2: torch.ones_like(e2)


def irls_cauchy(p, q, steps=4, outer=3, c=0.1):
    """Untrained reference: Cauchy IRLS around the same solver (scale c in metres), more GN steps."""
    with torch.no_grad():
        T = gn_solve_se3(p, q, lambda k, e2: torch.ones_like(e2), steps)
        for _ in range(outer):
            T = gn_solve_se3(p, q, lambda k, e2: 1.0 / (1.0 + e2 / c ** 2), steps, T0=T)
    return T


def pose_errors(T, T_gt):
    """Rotation error in degrees and translation error (m), per sample."""
    R = T[:, :3, :3].double()
    Rg = T_gt[:, :3, :3].double()
    c = (((R.transpose(-1, -2) @ Rg).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    return torch.rad2deg(torch.acos(c)), (T[:, :3, 3] - T_gt[:, :3, 3]).double().norm(dim=-1)


def pose_loss(T, T_gt):
    return ((T[:, :3, :3] - T_gt[:, :3, :3]) ** 2).sum((-1, -2)).mean() + \
        ((T[:, :3, 3] - T_gt[:, :3, 3]) ** 2).sum(-1).mean()


# --------------------------------------------------------------------------------------
# The same layer on a peer library (timing only)
# --------------------------------------------------------------------------------------
def _skew(v):
    z = torch.zeros_like(v[..., 0])
    return torch.stack([z, -v[..., 2], v[..., 1], v[..., 2], z, -v[..., 0], -v[..., 1], v[..., 0], z],
                       -1).reshape(*v.shape[:-1], 3, 3)


def import_pypose():
    """pypose, imported on a torch without torch.jit.script (which pypose 0.9.5 applies to one
    sparse-matrix helper at import; none of the calls below reaches it): the decorator as the
    identity there."""
    if not hasattr(torch.jit, "script"):
        torch.jit.script = lambda fn: fn
    import pypose
    return pypose


def make_peer_solver(name):
    """Return gn(p, q, w, steps) built on pypose or kornia, with the same math as gn_solve_se3
    (the Jacobian stacked, the normal equations by bmm, torch.linalg.solve)."""
    if name == "pypose":
        pp = import_pypose()

        def gn(p, q, weight_fn, steps=4, mu=1e-4):
            B, N = p.shape[:2]
            T = pp.identity_SE3(B, dtype=p.dtype)
            eye = torch.eye(6, dtype=p.dtype)
            I3 = torch.eye(3, dtype=p.dtype).expand(B, N, 3, 3)
            for k in range(steps):
                x = T[:, None].Act(p)                               # (B,N,3)
                r = x - q
                w = weight_fn(k, (r * r).sum(-1))
                w = w / w.mean(-1, keepdim=True).clamp_min(1e-8)
                J = torch.cat([I3, -_skew(x)], -1).reshape(B, 3 * N, 6)  # d(exp(d) T p)/dd, d=(u,w)
                JwT = (J * w.repeat_interleave(3, dim=1)[..., None]).transpose(1, 2)
                delta = -torch.linalg.solve(JwT @ J + mu * N * eye, JwT @ r.reshape(B, 3 * N, 1))[..., 0]
                T = pp.se3(delta).Exp() * T
            return T.matrix()
        return gn
    if name == "kornia":
        from kornia.geometry.liegroup import Se3

        def gn(p, q, weight_fn, steps=4, mu=1e-4):
            B, N = p.shape[:2]
            T = Se3.identity(B, dtype=p.dtype)
            eye = torch.eye(6, dtype=p.dtype)
            I3 = torch.eye(3, dtype=p.dtype).expand(B, N, 3, 3)
            for k in range(steps):
                M = T.matrix()
                x = p @ M[:, :3, :3].transpose(-1, -2) + M[:, None, :3, 3]       # T * p
                r = x - q
                w = weight_fn(k, (r * r).sum(-1))
                w = w / w.mean(-1, keepdim=True).clamp_min(1e-8)
                J = torch.cat([I3, -_skew(x)], -1).reshape(B, 3 * N, 6)
                JwT = (J * w.repeat_interleave(3, dim=1)[..., None]).transpose(1, 2)
                delta = -torch.linalg.solve(JwT @ J + mu * N * eye, JwT @ r.reshape(B, 3 * N, 1))[..., 0]
                T = Se3.exp(delta) * T      # kornia se3 tangent: (translation, rotation) as well
            return T.matrix()
        return gn
    raise ValueError(name)


def available_peers():
    out = []
    for name in ("pypose", "kornia"):
        try:
            if name == "pypose":
                import_pypose()
            else:
                from kornia.geometry.liegroup import Se3  # noqa: F401
            out.append(name)
        except Exception:
            pass
    return out


def _median_step_ms(step_loss, params, n_steps, warmup=3):
    """Median wall time (ms) of step_loss() -- a training step's forward -- with its backward and an
    Adam step on params."""
    opt = torch.optim.Adam(params, lr=1e-3)
    ts = []
    for i in range(n_steps + warmup):
        t0 = time.perf_counter()
        loss = step_loss()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if i >= warmup:
            ts.append(time.perf_counter() - t0)
    ts.sort()
    return 1e3 * ts[len(ts) // 2]


def time_train_steps(solver, net, data, n_steps, steps, warmup=3):
    """Median wall time (ms) of a full training step (forward through solver, backward, Adam)."""
    p, q, f, T_gt, _ = data
    return _median_step_ms(lambda: pose_loss(solver(p, q, lambda k, e2: net(f, e2, k), steps), T_gt),
                           net.parameters(), n_steps, warmup)


def time_weight_net(net, data, n_steps, steps, warmup=3):
    """Median wall time (ms) of the training step's weight-net share: its `steps` forward calls
    (one per Gauss-Newton step), their backward and the Adam step, without any solver -- the
    same work in a training step on any library."""
    p, q, f, _, _ = data
    e2 = ((p - q) ** 2).sum(-1)
    return _median_step_ms(lambda: sum(net(f, e2, k).mean() for k in range(steps)), net.parameters(), n_steps,
                           warmup)


def time_alternated(timers, rounds=4):
    """{name: median over rounds of timer()}, the timers run in turn within each round."""
    samples = {name: [] for name in timers}
    for _ in range(rounds):
        for name, timer in timers.items():
            samples[name].append(timer())
    return {name: sorted(v)[len(v) // 2] for name, v in samples.items()}


# --------------------------------------------------------------------------------------
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=300, help="training steps")
    ap.add_argument("--batch", type=int, default=32, help="samples per training step")
    ap.add_argument("--n-points", type=int, default=128, help="correspondences per sample")
    ap.add_argument("--gn-steps", type=int, default=4, help="unrolled Gauss-Newton steps")
    ap.add_argument("--n-test", type=int, default=1024, help="held-out samples")
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (0: torch default)")
    ap.add_argument("--no-peer", action="store_true", help="skip timing the pypose/kornia layer")
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    test_gen = torch.Generator().manual_seed(args.seed + 1_000_003)
    test = make_batch(args.n_test, args.n_points, test_gen)
    net = WeightNet(args.gn_steps)

    def evaluate(weights_fn):
        p, q, f, T_gt, _ = test
        with torch.no_grad():
            T = weights_fn(p, q, f)
        re, te = pose_errors(T, T_gt)
        return re, te

    unweighted = evaluate(lambda p, q, f: gn_solve_se3(p, q, lambda k, e2: torch.ones_like(e2), args.gn_steps))
    cauchy = evaluate(lambda p, q, f: irls_cauchy(p, q, args.gn_steps))
    oracle = evaluate(lambda p, q, f: gn_solve_se3(p, q, lambda k, e2: test[4].to(e2.dtype), args.gn_steps))

    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=args.steps)
    step_times = []
    t_train = time.perf_counter()
    log_every = max(1, args.steps // 8)
    for it in range(args.steps):
        p, q, f, T_gt, _ = make_batch(args.batch, args.n_points, gen)
        t0 = time.perf_counter()
        T = gn_solve_se3(p, q, lambda k, e2: net(f, e2, k), args.gn_steps)
        loss = pose_loss(T, T_gt)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        step_times.append(time.perf_counter() - t0)
        if it % log_every == 0 or it == args.steps - 1:
            re, te = pose_errors(T.detach(), T_gt)
            print(f"step {it:4d}  loss {loss.item():.5f}  train rot {re.mean().item():.3f} deg  "
                  f"trans {te.mean().item():.4f}")
    t_train = time.perf_counter() - t_train
    learned = evaluate(lambda p, q, f: gn_solve_se3(p, q, lambda k, e2: net(f, e2, k), args.gn_steps))
    st = sorted(step_times[min(5, len(step_times) - 1):])
    train_step_ms = 1e3 * st[len(st) // 2]

    # weight quality: mean weight (of the last GN step) on inliers vs outliers of the held-out set
    with torch.no_grad():
        wl = []
        gn_solve_se3(test[0], test[1], lambda k, e2: wl.append(net(test[2], e2, k)) or wl[-1], args.gn_steps)
        w = wl[-1]
        w_in, w_out = w[test[4]].mean().item(), w[~test[4]].mean().item()

    # the same layer on a peer library: same forward result? training-step time, alternated with
    # torchlie's and with the weight net's share of it
    peer_ms, peer_name, peer_dev, t_ms_same, net_ms = {}, None, {}, None, None
    if not args.no_peer:
        data = make_batch(args.batch, args.n_points, torch.Generator().manual_seed(7))
        timers = {"torchlie": lambda: time_train_steps(gn_solve_se3, WeightNet(args.gn_steps), data, 10,
                                                       args.gn_steps),
                  "weight net": lambda: time_weight_net(WeightNet(args.gn_steps), data, 10, args.gn_steps)}
        for name in available_peers():
            try:
                solver = make_peer_solver(name)
                with torch.no_grad():
                    fn = lambda k, e2: net(data[2], e2, k)
                    Tp = solver(data[0], data[1], fn, args.gn_steps)
                    Tt = gn_solve_se3(data[0], data[1], fn, args.gn_steps)
                peer_dev[name] = (Tp - Tt).abs().max().item()
                time_train_steps(solver, WeightNet(args.gn_steps), data, 1, args.gn_steps)
                timers[name] = (lambda s: lambda: time_train_steps(s, WeightNet(args.gn_steps), data, 10,
                                                                   args.gn_steps))(solver)
            except Exception as e:  # a peer API mismatch must not break the example
                print(f"[peer {name} skipped: {type(e).__name__}: {e}]")
        medians = time_alternated(timers)
        t_ms_same, net_ms = medians.pop("torchlie"), medians.pop("weight net")
        peer_ms = medians
        peer_name = next(iter(peer_ms), None)

    print()
    print(f"# Learned SE3 VO layer: {args.gn_steps} unrolled GN steps, {args.n_points} correspondences, "
          f"30-60% outliers (half coherent moving-object points); {args.steps} training steps of "
          f"{args.batch} samples in {t_train:.1f} s; held-out set of {args.n_test}")
    print()
    print("| solver (held-out) | mean rot err [deg] | median rot err [deg] | mean trans err [m] | median trans err [m] |")
    print("|---|---:|---:|---:|---:|")
    for name, (re, te) in [("unweighted GN", unweighted), ("Cauchy IRLS (hand-tuned, c=0.1 m)", cauchy),
                           ("learned weights (this layer)", learned), ("oracle inlier mask", oracle)]:
        print(f"| {name} | {re.mean().item():.3f} | {re.median().item():.3f} | {te.mean().item():.4f} | "
              f"{te.median().item():.4f} |")
    print()
    print(f"mean learned weight: inliers {w_in:.3f}, outliers {w_out:.3f}")
    print(f"training step (forward + backward through the solver + Adam, batch {args.batch}): "
          f"torchlie {train_step_ms:.2f} ms")
    if t_ms_same is not None:
        print(f"the same batch, alternated: torchlie {t_ms_same:.2f} ms/step, of which the weight net's forward, "
              f"backward and Adam step (the same on every library) {net_ms:.2f} ms")
    for name, ms in peer_ms.items():
        print(f"  same layer on {name}: {ms:.2f} ms/step, {ms / t_ms_same:.2f}x torchlie's; without the weight "
              f"net's share {(ms - net_ms) / (t_ms_same - net_ms):.2f}x; max |T_{name} - T_torchlie| = "
              f"{peer_dev[name]:.2e}")

    out = {
        "rot_err_deg_before": unweighted[0].mean().item(),
        "rot_err_deg_after": learned[0].mean().item(),
        "trans_err_before": unweighted[1].mean().item(),
        "trans_err_after": learned[1].mean().item(),
        "rot_err_deg_before_median": unweighted[0].median().item(),
        "rot_err_deg_after_median": learned[0].median().item(),
        "trans_err_before_median": unweighted[1].median().item(),
        "trans_err_after_median": learned[1].median().item(),
        "rot_err_deg_cauchy": cauchy[0].mean().item(),
        "trans_err_cauchy": cauchy[1].mean().item(),
        "rot_err_deg_oracle": oracle[0].mean().item(),
        "trans_err_oracle": oracle[1].mean().item(),
        "weight_inlier_mean": w_in,
        "weight_outlier_mean": w_out,
        "train_step_ms": train_step_ms,
        "train_time_s": t_train,
    }
    if peer_name is not None:
        out["train_step_ms_peer"] = peer_ms[peer_name]
        out["peer"] = peer_name
        out["train_step_ms_same_batch"] = t_ms_same
        out["weight_net_ms"] = net_ms
        for name, ms in peer_ms.items():
            out[f"train_step_ms_{name}"] = ms
            out[f"peer_max_pose_diff_{name}"] = peer_dev[name]
    if args.json:
        print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
