"""Thread safety, intra-op threading and memory stability of the C++ ops.

* 8 Python threads calling every op (forward and backward) concurrently get the results of
  serial calls (to 1e-14 relative, float64), for small batches and for batches large enough
  to be split by at::parallel_for;
* results are bitwise identical with torch.set_num_threads(1) and (2), and the ops respect
  the setting: with 1 thread no other thread of the process does the work, with 2 threads the
  intra-op pool takes a share of it (measured from per-thread CPU time in /proc);
* 100k forward+backward calls on a small batch leave the resident set size within 20 MB of
  where it started (no leak per call).
"""
from __future__ import annotations

import gc
import os
import random
import sys
import threading
import time

import pytest
import torch

from conftest import API_ARGS, GROUP_NAMES, SLOW, api_ops, group

NTHREADS = 8
LARGE = 2500  # > the kernels' light-op grain (2048): parallel_for splits it with 2 threads


@pytest.fixture
def intra_op_threads():
    old = torch.get_num_threads()
    yield torch.set_num_threads
    torch.set_num_threads(old)


def _inputs(name, batch, seed=0):
    G = group(name)
    g = torch.Generator().manual_seed(seed + 11 * GROUP_NAMES.index(name))
    r = lambda *s: torch.randn(*s, generator=g, dtype=torch.float64)  # noqa: E731
    k, d = G.dof, G.point_dim
    return {"v": 0.5 * r(batch, k), "X": G.exp(0.5 * r(batch, k)), "Y": G.exp(0.5 * r(batch, k)),
            "p": 0.3 * r(batch, d), "a": r(batch, k)}


def _env_keys(op):
    """op's inputs (conftest's table) by their names in _inputs: v the tangent of exp and the
    Jacobians, a the linear tangent of adjoint_apply / adjoint_transpose_apply, X / Y elements, p."""
    keys = {"tangent": "a" if op.startswith("adjoint_") else "v", "point": "p"}
    return tuple(("X", "Y")[i] if kind == "element" else keys[kind] for i, kind in enumerate(API_ARGS[op]))


# the kernel ops with Euclidean points (of the Jacobians: jl and jr_inv)
OPS = {op: _env_keys(op) for op in api_ops(homogeneous=False, derived=False)
       if op not in ("jr", "jl_inv")}


def _run(G, op, env, backward=True):
    """Output and gradients (of a fixed weighted sum) of one op."""
    args = [env[a].detach().requires_grad_(backward) for a in OPS[op]]
    out = getattr(G, op)(*args)
    if not backward:
        return [out.detach()]
    w = torch.cos(torch.arange(out.numel(), dtype=out.dtype)).reshape(out.shape)
    grads = torch.autograd.grad((out * w).sum(), args)
    return [out.detach()] + [g.detach() for g in grads]


def _rel(a, b):
    d = (a - b).abs().max().item() if a.numel() else 0.0
    return d / max(1.0, b.abs().max().item() if b.numel() else 1.0)


def _tasks(batch):
    envs = {name: _inputs(name, batch) for name in GROUP_NAMES}
    return [(name, op, envs[name]) for name in GROUP_NAMES for op in OPS]


@pytest.mark.parametrize("batch,intra", [pytest.param(16, 1, id="small-batch"),
                                         pytest.param(LARGE, 2, id="large-batch-2-intra-op-threads", marks=SLOW)])
def test_threads_get_serial_results(batch, intra, intra_op_threads):
    intra_op_threads(intra)
    tasks = _tasks(batch)
    serial = {(n, op): _run(group(n), op, env) for n, op, env in tasks}
    repeats = 3 if batch < 100 else 1
    barrier = threading.Barrier(NTHREADS)
    worst = [0.0] * NTHREADS
    errors = []

    def worker(i):
        try:
            order = list(tasks) * repeats
            random.Random(i).shuffle(order)
            barrier.wait()
            for n, op, env in order:
                got = _run(group(n), op, env)
                for a, b in zip(got, serial[(n, op)]):
                    e = _rel(a, b)
                    if not e <= 1e-14:
                        errors.append(f"thread {i}: {n}.{op}: rel. difference {e:.2e}")
                    worst[i] = max(worst[i], e)
        except Exception as ex:  # pragma: no cover - reported below
            errors.append(f"thread {i}: {type(ex).__name__}: {ex}")

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(NTHREADS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    assert not any(t.is_alive() for t in threads), "a worker thread hung"
    assert not errors, "; ".join(errors[:10])


def test_forward_only_concurrency_no_grad(intra_op_threads):
    """The no-grad fast path (ops called directly) from 8 threads at once."""
    intra_op_threads(2)
    tasks = _tasks(LARGE // 2)
    serial = {(n, op): _run(group(n), op, env, backward=False)[0] for n, op, env in tasks}
    errors = []

    def worker(i):
        with torch.no_grad():
            for n, op, env in tasks[i::2] + tasks:
                out = getattr(group(n), op)(*[env[a] for a in OPS[op]])
                if not torch.equal(out, serial[(n, op)]):
                    errors.append(f"thread {i}: {n}.{op}")

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(NTHREADS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    assert not errors, errors[:10]


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_results_identical_with_1_and_2_threads(name, intra_op_threads):
    G = group(name)
    env = _inputs(name, LARGE, seed=3)
    out = {}
    for n in (1, 2):
        intra_op_threads(n)
        out[n] = {op: _run(G, op, env) for op in OPS}
    for op in OPS:
        for i, (a, b) in enumerate(zip(out[1][op], out[2][op])):
            assert torch.equal(a, b), f"{name}.{op}: result {i} differs between 1 and 2 intra-op threads"


def _thread_cpu_ticks():
    ticks = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                rest = f.read().rsplit(")", 1)[1].split()
        except OSError:  # the thread exited
            continue
        ticks[int(tid)] = int(rest[11]) + int(rest[12])  # utime + stime
    return ticks


def _cpu_share_of_other_threads(fn, min_ticks=40):
    """Fraction of the process CPU time spent outside the calling thread while fn runs
    repeatedly (at least min_ticks clock ticks in all)."""
    me = threading.get_native_id()
    before = _thread_cpu_ticks()
    deadline = time.time() + 60
    while True:
        fn()
        after = _thread_cpu_ticks()
        total = sum(after.get(t, 0) - before.get(t, 0) for t in after)
        if total >= min_ticks or time.time() > deadline:
            break
    mine = after.get(me, 0) - before.get(me, 0)
    return (total - mine) / max(total, 1), total


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="per-thread CPU time from /proc")
def test_ops_respect_set_num_threads(intra_op_threads):
    G = group("SL3")
    X = _inputs("SL3", 20000, seed=5)["X"]  # SL3.log: heavy per element, grain 64
    with torch.no_grad():
        intra_op_threads(1)
        share1, total1 = _cpu_share_of_other_threads(lambda: G.log(X))
        intra_op_threads(2)
        share2, total2 = _cpu_share_of_other_threads(lambda: G.log(X))
    assert share1 <= 0.05, f"with 1 thread, {share1:.0%} of {total1} ticks ran on other threads"
    assert share2 >= 0.15, f"with 2 threads, only {share2:.0%} of {total2} ticks ran on other threads"


def _rss_bytes():
    try:
        import psutil
        return psutil.Process().memory_info().rss
    except ImportError:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


@SLOW
def test_100k_forward_backward_calls_do_not_grow_memory(intra_op_threads):
    intra_op_threads(1)
    calls = []
    for name in GROUP_NAMES:
        G = group(name)
        env = _inputs(name, 4, seed=9)
        v = env["v"].requires_grad_(True)
        X = env["X"].requires_grad_(True)
        p = env["p"].requires_grad_(True)
        ones = {
            "exp": torch.ones(4, G.matrix_size, G.matrix_size, dtype=torch.float64),
            "log": torch.ones(4, G.dof, dtype=torch.float64),
            "act": torch.ones(4, G.point_dim, dtype=torch.float64),
            "jl": torch.ones(4, G.dof, G.dof, dtype=torch.float64),
        }
        grad = torch.autograd.grad
        calls += [
            (lambda G=G, v=v, o=ones["exp"]: grad(G.exp(v), v, o)),
            (lambda G=G, X=X, o=ones["log"]: grad(G.log(X), X, o)),
            (lambda G=G, X=X, p=p, o=ones["act"]: grad(G.act(X, p), (X, p), o)),
            (lambda G=G, v=v, o=ones["jl"]: grad(G.jl(v), v, o)),
        ]
    n_total = 100_000

    def loop(n):
        m = len(calls)
        for i in range(n):
            calls[i % m]()

    loop(3000)  # warm-up: allocator caches, lazily created autograd state
    gc.collect()
    start = _rss_bytes()
    t0 = time.time()
    loop(n_total)
    gc.collect()
    grown = _rss_bytes() - start
    assert grown < 20 * 2 ** 20, (f"RSS grew by {grown / 2 ** 20:.1f} MB over {n_total} forward+backward "
                                  f"calls ({time.time() - t0:.1f} s)")
