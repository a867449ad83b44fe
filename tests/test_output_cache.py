"""The output cache of the CPU kernels (csrc/output_cache.h, torchlie/_memory.py).

Large outputs (>= 128 KiB) come from a bounded cache of freed blocks. What must hold:
* a freed output's block serves the next request of its size (same address, counted as a hit),
  and the results are the same bits as with the cache disabled: a reused block never leaks its
  old contents into an output, and two live outputs never share memory;
* memory still referenced (a NumPy view, a view tensor, an autograd-saved output) is not reused;
* the limit is kept: 0 disables caching, a smaller limit evicts least recently freed first,
  ``empty_output_cache`` frees everything free; outputs under 128 KiB bypass the cache;
* outputs are ordinary tensors: resize_ works, a block freed on another thread returns, a forked
  child can allocate (the lock is not inherited held), the profiler's memory tracking sees the
  allocation and the free of each output, and backward outputs use it too;
* bad arguments raise TypeError / ValueError; TORCHLIE_OUTPUT_CACHE_MB sets the limit at import;
* copy-on-write clones (torch._lazy_clone) of an output share its block until one is written,
  and the block returns to the cache when the last of them is freed.
"""
from __future__ import annotations

import os
import subprocess
import sys
import threading

import numpy as np
import pytest
import torch

import torchlie

B = 8192  # SE3 exp float64 output: 8192 * 16 * 8 bytes = 1 MiB, well above the 128 KiB threshold
MIB = 1 << 20


@pytest.fixture(autouse=True)
def fresh_cache():
    """Each test starts from an empty cache with the default limit and restores it after."""
    torchlie.empty_output_cache()
    old = torchlie.set_output_cache_limit(1 << 30)
    yield
    torchlie.set_output_cache_limit(old)
    torchlie.empty_output_cache()


def _v(seed, n=B, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, 6, generator=g, dtype=dtype)


def _uncached(fn):
    """fn() with the cache disabled (a fresh allocation for every output)."""
    old = torchlie.set_output_cache_limit(0)
    try:
        return fn()
    finally:
        torchlie.set_output_cache_limit(old)


def test_freed_block_is_reused_and_results_are_unchanged():
    v1, v2 = _v(1), _v(2)
    expected = _uncached(lambda: torchlie.SE3.exp(v2).clone())
    X = torchlie.SE3.exp(v1)
    ptr = X.data_ptr()
    X.fill_(float("nan"))  # what a stale block would leak
    del X
    info = torchlie.output_cache_info()
    assert info["cached_blocks"] == 1 and info["cached_bytes"] >= B * 16 * 8
    Y = torchlie.SE3.exp(v2)
    after = torchlie.output_cache_info()
    assert Y.data_ptr() == ptr
    assert after["hits"] == info["hits"] + 1 and after["cached_blocks"] == 0
    assert torch.equal(Y, expected)


def test_live_outputs_never_share_memory():
    outs = [torchlie.SE3.exp(_v(s)) for s in range(4)]
    copies = [o.clone() for o in outs]
    del outs[1]
    outs.append(torchlie.SE3.exp(_v(10)))  # may take the freed block, never a live one
    ptrs = {o.data_ptr() for o in outs}
    assert len(ptrs) == len(outs)
    for o, c in zip(outs[:3], copies[:1] + copies[2:]):  # the survivors, unchanged
        assert torch.equal(o, c)


def test_referenced_memory_is_not_reused():
    X = torchlie.SE3.exp(_v(1))
    ptr = X.data_ptr()
    as_numpy = X.numpy()
    view = X[100:200]
    saved_v = _v(2).requires_grad_()
    Z = torchlie.SE3.exp(saved_v)  # saved for backward by the C++ node
    z_ptr, z_copy = Z.data_ptr(), Z.detach().clone()
    loss = (Z * 2).sum()  # keeps the graph, so the node's saved output, alive
    snapshot = as_numpy.copy()
    del X, Z
    others = [torchlie.SE3.exp(_v(s)) for s in range(3, 6)]
    assert all(o.data_ptr() not in (ptr, z_ptr) for o in others)
    assert np.array_equal(as_numpy, snapshot)
    assert torch.equal(view, torch.from_numpy(snapshot[100:200]))
    g, = torch.autograd.grad(loss, saved_v)  # the backward reads the saved output: unchanged
    expected, = torch.autograd.grad((torchlie.SE3.exp(saved_v) * 2).sum(), saved_v)
    assert torch.equal(g, expected)
    del others


def test_limit_zero_disables_and_small_limit_evicts_oldest():
    torchlie.set_output_cache_limit(0)
    X = torchlie.SE3.exp(_v(1))
    del X
    assert torchlie.output_cache_info()["cached_blocks"] == 0
    torchlie.set_output_cache_limit(1 << 30)
    a, b, c = (torchlie.SE3.exp(_v(s)) for s in range(3))
    pa, pb, pc = a.data_ptr(), b.data_ptr(), c.data_ptr()
    size = torchlie.output_cache_info()["live_bytes"] // 3
    del a, b, c  # freed in the order a, b, c
    assert torchlie.output_cache_info()["cached_blocks"] == 3
    torchlie.set_output_cache_limit(2 * size)  # evicts a, the least recently freed
    info = torchlie.output_cache_info()
    assert info["cached_blocks"] == 2 and info["cached_bytes"] == 2 * size
    assert torchlie.SE3.exp(_v(9)).data_ptr() in {pb, pc}
    torchlie.empty_output_cache()
    assert torchlie.output_cache_info()["cached_bytes"] == 0


def test_block_larger_than_limit_is_freed():
    torchlie.set_output_cache_limit(MIB // 2)  # smaller than one 1 MiB output
    X = torchlie.SE3.exp(_v(1))
    del X
    assert torchlie.output_cache_info()["cached_blocks"] == 0


def test_small_outputs_bypass_the_cache():
    before = torchlie.output_cache_info()
    Y = torchlie.SE3.exp(_v(1, n=64))  # 8 KiB
    del Y
    after = torchlie.output_cache_info()
    assert (after["hits"], after["misses"], after["cached_blocks"]) == (before["hits"], before["misses"], 0)


def test_block_serves_only_requests_close_to_its_size():
    X = torchlie.SE3.exp(_v(1))
    ptr = X.data_ptr()
    del X
    small = torchlie.SE3.exp(_v(2, n=B // 2))  # half the size: a new block, the large one stays
    assert small.data_ptr() != ptr and torchlie.output_cache_info()["cached_blocks"] == 1
    close = torchlie.SE3.exp(_v(3, n=B - 100))  # within 1/8 of the block: reuses it
    assert close.data_ptr() == ptr


def test_resize_of_an_output_keeps_its_values():
    X = torchlie.SE3.exp(_v(1))
    head = X[:10].clone()
    X.resize_(4 * B, 4, 4)
    assert torch.equal(X[:10], head)
    X.resize_(10, 4, 4)
    assert torch.equal(X, head)


def test_block_freed_on_another_thread_returns():
    X = torchlie.SE3.exp(_v(1))
    ptr = X.data_ptr()
    box = [X]
    del X
    t = threading.Thread(target=box.clear)
    t.start()
    t.join()
    assert torchlie.output_cache_info()["cached_blocks"] == 1
    assert torchlie.SE3.exp(_v(2)).data_ptr() == ptr


def test_concurrent_allocation_and_free_from_threads():
    v = _v(1)
    expected = torchlie.SE3.exp(v)
    errors = []

    def worker():
        try:
            for _ in range(50):
                if not torch.equal(torchlie.SE3.exp(v), expected):
                    errors.append("mismatch")
        except Exception as e:  # pragma: no cover - reported below
            errors.append(repr(e))
    threads = [threading.Thread(target=worker) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    del expected
    info = torchlie.output_cache_info()
    assert info["live_bytes"] == 0 and info["cached_blocks"] >= 1


def test_forked_child_can_allocate():
    # (no skip for platforms without os.fork: the extension registers a pthread_atfork handler,
    # so every platform it builds on is POSIX and has fork)
    X = torchlie.SE3.exp(_v(1))
    del X  # the child inherits a cached block
    pid = os.fork()
    if pid == 0:  # child: allocate, free, reuse; exit code says whether it worked
        try:
            ok = torch.equal(torchlie.SE3.exp(_v(2)), _uncached(lambda: torchlie.SE3.exp(_v(2))))
            os._exit(0 if ok else 3)
        except BaseException:
            os._exit(4)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0


def test_profiler_memory_tracking_sees_outputs():
    from torch.profiler import ProfilerActivity, profile
    v = _v(1)
    torchlie.SE3.exp(v)  # leaves a cached block: the profiled call is a hit
    assert torchlie.output_cache_info()["cached_blocks"] == 1
    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        X = torchlie.SE3.exp(v)
        del X
    sizes = []

    def walk(node):
        ef = node.extra_fields
        if type(ef).__name__ == "_ExtraFields_Allocation":
            sizes.append(ef.alloc_size)
        for c in node.children:
            walk(c)
    for root in prof.profiler.kineto_results.experimental_event_tree():
        walk(root)
    nbytes = B * 16 * 8
    assert nbytes in sizes and -nbytes in sizes


def test_backward_outputs_use_the_cache():
    v = _v(1).requires_grad_()
    X = torchlie.SE3.exp(v)
    g1, = torch.autograd.grad(X, v, torch.ones_like(X), retain_graph=True)
    ptr = g1.data_ptr()  # (B, 6) float64 = 384 KiB
    del g1
    hits = torchlie.output_cache_info()["hits"]
    g2, = torch.autograd.grad(X, v, torch.ones_like(X))
    assert g2.data_ptr() == ptr and torchlie.output_cache_info()["hits"] == hits + 1


@pytest.mark.parametrize("dtype", [torch.float32, torch.float16, torch.bfloat16])
def test_other_dtypes_reuse_and_match(dtype):
    v = _v(1, dtype=dtype)
    expected = _uncached(lambda: torchlie.SE3.exp(v).clone())
    for _ in range(3):
        assert torch.equal(torchlie.SE3.exp(v), expected)
    assert torchlie.output_cache_info()["hits"] >= 2


def test_bad_arguments():
    with pytest.raises(TypeError, match="int number of bytes"):
        torchlie.set_output_cache_limit(1.5)
    with pytest.raises(TypeError):
        torchlie.set_output_cache_limit(True)
    with pytest.raises(ValueError, match=">= 0"):
        torchlie.set_output_cache_limit(-1)


@pytest.mark.parametrize("env, expected", [("0", 0), ("64", 64 * MIB), (None, 1024 * MIB)])
def test_environment_variable_sets_the_limit(env, expected):
    e = dict(os.environ)
    e.pop("TORCHLIE_OUTPUT_CACHE_MB", None)
    if env is not None:
        e["TORCHLIE_OUTPUT_CACHE_MB"] = env
    code = "import torchlie; print(torchlie.output_cache_info()['limit_bytes'])"
    out = subprocess.run([sys.executable, "-c", code], env=e, capture_output=True, text=True, check=True)
    assert int(out.stdout.strip()) == expected


def test_lazy_clone_of_an_output_is_copy_on_write():
    X = torchlie.SE3.exp(_v(3))
    expected = X.clone()
    ptr = X.data_ptr()
    Y = torch._lazy_clone(X)
    assert torch.equal(Y, expected)
    Y[0, 0, 0] = 7.0  # the write materialises Y's own copy; X keeps its values and block
    assert X.data_ptr() == ptr and torch.equal(X, expected) and Y[0, 0, 0].item() == 7.0
    assert torch.equal(Y[1:], expected[1:])
    Z = torch._lazy_clone(X)
    X[0, 0, 0] = -1.0  # a write through the original: the clone keeps the old values
    assert torch.equal(Z, expected) and X[0, 0, 0].item() == -1.0
    del X, Y, Z
    info = torchlie.output_cache_info()
    assert info["cached_blocks"] >= 1 and info["live_bytes"] == 0
    W = torchlie.SE3.exp(_v(4))
    assert torch.equal(W, _uncached(lambda: torchlie.SE3.exp(_v(4)).clone()))
