"""DistributedDataParallel training of the VO example's layer (examples/vo_layer.py).

Two CPU processes (gloo, started with torch.multiprocessing.spawn, so the group objects the
model reaches are pickled and loaded as the module-level torchlie.SE3) train the layer on the two
halves of a global batch; DDP averages the gradients, and the loss is a mean over the samples,
so the parameters after each step equal single-process training on the whole batch (float64).
"""
from __future__ import annotations

import copy
import datetime
import os
import socket
import sys
import tempfile
import time

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from conftest import SLOW

EXAMPLES = os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, "examples")
WORLD = 2
STEPS = 3
BATCH = 8  # global batch, split in two
POINTS = 24
GN_STEPS = 2


def _vo_layer():
    if EXAMPLES not in sys.path:
        sys.path.insert(0, EXAMPLES)
    import vo_layer

    return vo_layer


class _Model(torch.nn.Module):
    """The example's layer as one module: WeightNet and the SE3 Gauss-Newton solver; the group
    object is an attribute, so it travels with the pickled model."""

    def __init__(self):
        super().__init__()
        import torchlie

        vo = _vo_layer()
        self.group = torchlie.SE3
        self.net = vo.WeightNet(GN_STEPS, hidden=16)

    def forward(self, p, q, f):
        vo = _vo_layer()
        assert self.group is vo.SE3
        return vo.gn_solve_se3(p, q, lambda k, e2: self.net(f, e2, k), GN_STEPS)


def _data():
    vo = _vo_layer()
    gen = torch.Generator().manual_seed(3)
    return [vo.make_batch(BATCH, POINTS, gen, dtype=torch.float64) for _ in range(STEPS)]


def _train(model, batches, rows):
    """STEPS SGD steps on the given rows of each batch; the gradients of the last step and the
    final parameters."""
    vo = _vo_layer()
    opt = torch.optim.SGD(model.parameters(), lr=0.05)
    for p, q, f, T_gt, _ in batches:
        opt.zero_grad()
        T = model(p[rows], q[rows], f[rows])
        vo.pose_loss(T, T_gt[rows]).backward()
        opt.step()
    module = model.module if isinstance(model, torch.nn.parallel.DistributedDataParallel) else model
    return ([w.grad.detach().clone() for w in module.parameters()],
            [w.detach().clone() for w in module.parameters()])


def _worker(rank, port, model, batches, out_dir):
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=WORLD,
                            timeout=datetime.timedelta(seconds=30))
    try:
        import torchlie

        assert model.group is torchlie.SE3  # loaded as the module-level object
        # spawn passes the tensors in shared memory: each rank trains its own copy
        model = copy.deepcopy(model)
        ddp = torch.nn.parallel.DistributedDataParallel(model)
        half = BATCH // WORLD
        grads, params = _train(ddp, batches, slice(rank * half, (rank + 1) * half))
        torch.save({"grads": grads, "params": params}, os.path.join(out_dir, f"rank{rank}.pt"))
    finally:
        dist.destroy_process_group()


def _free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@SLOW
def test_ddp_training_equals_single_process_training():
    torch.manual_seed(0)
    model = _Model().double()
    batches = _data()
    expected_grads, expected_params = _train(copy.deepcopy(model), batches, slice(0, BATCH))
    with tempfile.TemporaryDirectory() as out_dir:
        ctx = mp.start_processes(_worker, args=(_free_port(), model, batches, out_dir), nprocs=WORLD,
                                 join=False, start_method="spawn")
        # a hung rendezvous or collective fails the test instead of blocking it
        deadline = 60
        t0 = time.monotonic()
        while not ctx.join(timeout=1):
            if time.monotonic() - t0 > deadline:
                for proc in ctx.processes:
                    proc.kill()
                pytest.fail(f"the DDP workers did not finish in {deadline} s")
        results = [torch.load(os.path.join(out_dir, f"rank{r}.pt")) for r in range(WORLD)]
    assert len(expected_params) == len(list(model.parameters())) > 0
    # all-reduce sums the two halves' gradients in another order than one backward over the whole
    # batch: measured 1.7e-17 apart on gradients of size 8.7e-2 (parameters 3.5e-18)
    for res in results:
        for got, want in zip(res["grads"], expected_grads):
            torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)
        for got, want in zip(res["params"], expected_params):
            torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)
    # the training moved the parameters (the comparison is not of untouched weights)
    assert any((a - b).abs().max() > 1e-6 for a, b in zip(expected_params, model.parameters()))
