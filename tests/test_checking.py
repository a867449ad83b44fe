"""Check mode: torchlie.checking() / torchlie.set_checking(bool).

With checking on, every op that takes group elements validates them and raises ValueError
naming the op, the first offending batch index and what is wrong: a non-orthogonal rotation
block, a rotation block with det != +1, det != 1 (SL3), a linear block with det <= 0 (Aff2),
a wrong structural last row, a non-finite entry. Off by default, and then invalid input raises
nothing.
"""
from __future__ import annotations

import re
import subprocess
import sys

import pytest
import torch

import torchlie
from conftest import API_ARGS, GROUP_NAMES, ROTATION_GROUPS, api_ops, element_positions, group

STRUCTURAL = ["SE2", "Sim2", "Aff2", "SE3", "Sim3"]  # groups with a structural last row
BATCH = (2, 3)


@pytest.fixture(autouse=True)
def _restore_checking():
    torchlie.set_checking(False)
    yield
    torchlie.set_checking(False)


def _valid(name, dtype=torch.float64, seed=0):
    G = group(name)
    g = torch.Generator().manual_seed(seed)
    return G.exp(0.5 * torch.randn(*BATCH, G.dof, generator=g, dtype=torch.float64)).to(dtype)


def _rot(name):
    return 3 if name in ("SO3", "SE3", "Sim3") else 2


# corruption name -> (groups, function X -> X' applied to one element, expected words)
def _non_orthogonal(name, X):
    X[0, 0] += 1e-2
    return X


def _reflection(name, X):
    r = _rot(name)
    X[:r, 0] = -X[:r, 0]
    return X


def _sl3_det(name, X):
    return X * 1.05


def _aff2_det(name, X):
    X[:2, 0] = -X[:2, 0]
    return X


def _structural_offdiag(name, X):
    n = X.shape[-1]
    X[n - 1, 0] = 0.25
    return X


def _structural_corner(name, X):
    n = X.shape[-1]
    X[n - 1, n - 1] = -0.5 if name in ("Sim2", "Sim3") else 2.0
    return X


def _nan(name, X):
    X[0, 1] = float("nan")
    return X


def _inf(name, X):
    X[1, 0] = float("inf")
    return X


CORRUPTIONS = {
    "non_orthogonal": (ROTATION_GROUPS, _non_orthogonal, r"non-orthogonal rotation"),
    "reflection": (ROTATION_GROUPS, _reflection, r"det != \+1"),
    "sl3_det": (["SL3"], _sl3_det, r"det != 1"),
    "aff2_det": (["Aff2"], _aff2_det, r"det <= 0"),
    "structural_offdiag": (STRUCTURAL, _structural_offdiag, r"structural last row"),
    "structural_corner": (STRUCTURAL, _structural_corner, r"structural last row"),
    "nan": (GROUP_NAMES, _nan, r"non-finite"),
    "inf": (GROUP_NAMES, _inf, r"non-finite"),
}


def _corruption_params():
    return [pytest.param(name, c, id=f"{name}-{c}")
            for c, (groups, _, _) in CORRUPTIONS.items() for name in groups]


def _corrupt(name, X, corruption, indices):
    X = X.clone()
    fn = CORRUPTIONS[corruption][1]
    for idx in indices:
        X[idx] = fn(name, X[idx].clone())
    return X


def _element_ops(name):
    """(op label, callable(X) running an op with X as one of its group-element arguments): every
    kernel op of conftest's table with Euclidean points, once per element argument (compose:
    first and second), the other arguments fixed."""
    G = group(name)
    k, d = G.dof, G.point_dim
    p = 0.2 * torch.ones(*BATCH, d, dtype=torch.float64)
    a = torch.linspace(-1, 1, k, dtype=torch.float64).expand(*BATCH, k)

    def other(kind, X):
        if kind == "element":
            return G.identity(*BATCH, dtype=X.dtype)
        return (p if kind == "point" else a).to(X.dtype)

    def run(op, pos):
        def fn(X):
            args = [X if i == pos else other(kind, X) for i, kind in enumerate(API_ARGS[op])]
            return getattr(G, op)(*args)
        return fn

    return [(op, run(op, pos)) for op in api_ops(homogeneous=False, derived=False) for pos in element_positions(op)]


@pytest.mark.parametrize("name,corruption", _corruption_params())
def test_invalid_element_raises_naming_first_index_and_reason(name, corruption):
    X = _corrupt(name, _valid(name), corruption, [(1, 0), (1, 2)])
    words = CORRUPTIONS[corruption][2]
    with torchlie.checking():
        for op, fn in _element_ops(name):
            with pytest.raises(ValueError) as ei:
                fn(X)
            msg = str(ei.value)
            assert f"{name}.{op}" in msg, msg
            assert "batch index (1, 0)" in msg, msg
            assert re.search(words, msg), msg


@pytest.mark.parametrize("name,corruption", _corruption_params())
def test_off_by_default_no_error_on_invalid_input(name, corruption):
    X = _corrupt(name, _valid(name), corruption, [(1, 0)])
    for _, fn in _element_ops(name):
        fn(X)  # no exception
    with torchlie.checking(False):
        for _, fn in _element_ops(name):
            fn(X)


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_first_offending_index_over_all_reasons(name):
    """The reported index is the first invalid element in row-major batch order, whatever is
    wrong with the later ones (here: (0, 1) has one problem, (1, 0) and (1, 2) another)."""
    first = "structural_offdiag" if name in STRUCTURAL else ("sl3_det" if name == "SL3" else "non_orthogonal")
    X = _corrupt(name, _valid(name), first, [(0, 1)])
    X = _corrupt(name, X, "nan", [(1, 0), (1, 2)])
    with torchlie.checking(), pytest.raises(ValueError) as ei:
        group(name).log(X)
    msg = str(ei.value)
    assert "batch index (0, 1)" in msg and re.search(CORRUPTIONS[first][2], msg), msg


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_index_formats(name):
    """A 1-D batch names (i,), an unbatched element ()."""
    G = group(name)
    X = _valid(name).reshape(-1, G.matrix_size, G.matrix_size)
    Xb = _corrupt(name, X, "nan", [(4,)])
    with torchlie.checking():
        with pytest.raises(ValueError, match=r"batch index \(4,\)"):
            G.inv(Xb)
        with pytest.raises(ValueError, match=r"batch index \(\)"):
            G.inv(Xb[4])


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32], ids=["float64", "float32"])
@pytest.mark.parametrize("name", GROUP_NAMES)
def test_valid_elements_pass(name, dtype):
    G = group(name)
    elems = [_valid(name, dtype, seed) for seed in range(3)]
    elems.append(G.random(*BATCH, generator=torch.Generator().manual_seed(3), dtype=dtype))
    elems.append(G.identity(*BATCH, dtype=dtype))
    with torchlie.checking():
        for X in elems:
            for _, fn in _element_ops(name):
                fn(X)
            G.interpolate(X, G.identity(*BATCH, dtype=dtype), 0.5)
            G.retract(X, torch.zeros(*BATCH, G.dof, dtype=dtype))
            G.exp(torch.zeros(G.dof, dtype=dtype))  # tangents are not elements: nothing to check


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_checks_the_autograd_path_and_skips_meta(name):
    G = group(name)
    X = _corrupt(name, _valid(name), "nan", [(0, 2)]).requires_grad_(True)
    with torchlie.checking():
        with pytest.raises(ValueError, match=r"batch index \(0, 2\)"):
            G.log(X)
        with pytest.raises(ValueError, match=r"batch index \(0, 2\)"):
            G.inv(X)
        meta = torch.empty(*BATCH, G.matrix_size, G.matrix_size, device="meta")
        assert G.log(meta).shape == BATCH + (G.dof,)


def test_set_checking_and_context_manager_nesting():
    G = torchlie.SE3
    X = _corrupt("SE3", _valid("SE3"), "nan", [(0, 0)])
    G.log(X)
    torchlie.set_checking(True)
    with pytest.raises(ValueError):
        G.log(X)
    with torchlie.checking(False):
        G.log(X)  # disabled inside
        with torchlie.checking():
            with pytest.raises(ValueError):
                G.log(X)
        G.log(X)  # back to disabled
    with pytest.raises(ValueError):
        G.log(X)  # back to the global setting
    torchlie.set_checking(False)
    G.log(X)


def test_context_manager_restores_on_exception():
    G = torchlie.SO3
    X = _corrupt("SO3", _valid("SO3"), "non_orthogonal", [(0, 0)])
    with pytest.raises(RuntimeError):
        with torchlie.checking():
            raise RuntimeError("boom")
    G.log(X)  # off again
    with pytest.raises(ValueError):
        with torchlie.checking():
            G.log(X)
    G.log(X)


def test_off_by_default_in_a_fresh_interpreter():
    code = (
        "import torch, torchlie\n"
        "X = torchlie.SE3.identity(2, dtype=torch.float64)\n"
        "X[1, 0, 0] = float('nan')\n"
        "torchlie.SE3.log(X); torchlie.SE3.inv(X); torchlie.SL3.log(2 * torch.eye(3))\n"
        "with torchlie.checking():\n"
        "    try:\n"
        "        torchlie.SE3.log(X)\n"
        "    except ValueError as e:\n"
        "        print('raised:', e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "raised:" in out.stdout and "batch index (1,)" in out.stdout, out.stdout
