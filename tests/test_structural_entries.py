"""inv writes the exact structural entries on every path, so the CPU kernels, the reference path
and the first-order and create_graph gradients agree also on elements whose structural entries
have drifted (accumulated rounding in a long chain of compositions)."""
from __future__ import annotations

import pytest
import torch

import torchlie

from conftest import exp_ref, random_tangents

F64 = torch.float64


def _drifted(name, drift=1e-3):
    G = getattr(torchlie, name)
    X = exp_ref(name, random_tangents(name, 4, scale=0.6, seed=3))
    n = G.matrix_size
    X[..., n - 1, n - 1] += drift
    return X


@pytest.mark.parametrize("name", ["SE2", "SE3"])
def test_inv_writes_the_structural_row(name):
    G = getattr(torchlie, name)
    X = _drifted(name)
    Y = G.inv(X)
    n = G.matrix_size
    assert torch.equal(Y[..., n - 1, :], torch.eye(n, dtype=F64)[n - 1].expand(4, n))
    torch.testing.assert_close(Y, torchlie.reference.inv(G.info, X), rtol=0, atol=1e-15)


@pytest.mark.parametrize("op", ["adjoint", "adjoint_apply", "adjoint_transpose_apply"])
@pytest.mark.parametrize("name", ["SE2", "SE3"])
def test_first_order_and_create_graph_gradients_agree(name, op):
    G = getattr(torchlie, name)
    X = _drifted(name).requires_grad_(True)
    a = random_tangents(name, 4, scale=0.6, seed=4)
    f = (lambda X: G.adjoint(X)) if op == "adjoint" else (lambda X: getattr(G, op)(X, a))
    w = torch.linspace(-1, 1, f(X).numel(), dtype=F64).reshape(f(X).shape)
    (g1,) = torch.autograd.grad((f(X) * w).sum(), X)                      # C++ backward
    (g2,) = torch.autograd.grad((f(X) * w).sum(), X, create_graph=True)   # reference formulas
    torch.testing.assert_close(g1, g2.detach(), rtol=1e-12, atol=1e-12)
