"""Every registered op validates every operand before a kernel reads memory.

Generated over all groups and every forward and backward op of the op table
(torchlie/_optable.py): each tensor operand in turn is shrunk, grown, given an integer dtype, given
another floating dtype (saved tensors must share one dtype; the gradient may differ and is
converted) or replaced by a zero-dimensional tensor, and the op must raise ValueError or TypeError
-- on CPU tensors (the C++ kernels) and on meta tensors (the fake kernels) alike. Plus the
reproducers of out-of-bounds reads through the backward ops and through saved-tensor hooks.
"""
from __future__ import annotations

import pytest
import torch

import torchlie
from torchlie._optable import JACOBIAN_KINDS, OPS

from conftest import (DIMS, GROUP_NAMES, exp_ref, normal_equation_inputs, projection_inputs, random_points,
                      random_tangents)

F64 = torch.float64
B = 8


def _forward_args(name, op_name):
    k, n, d = DIMS[name]
    X = exp_ref(name, random_tangents(name, B, scale=0.5, seed=1))
    Y = exp_ref(name, random_tangents(name, B, scale=0.5, seed=2))
    v = random_tangents(name, B, scale=0.5, seed=3)
    p = random_points(name, B)
    if op_name == "act_normal_equations":
        return normal_equation_inputs(name, X)
    if op_name == "project_normal_equations":
        return projection_inputs(name, X)
    return {
        "exp": (v,), "log": (X,), "inv": (X,), "compose": (X, Y), "act": (X, p),
        "act_jacobian": (X, p), "adjoint": (X,), "adjoint_apply": (X, v),
        "adjoint_transpose_apply": (X, v), "jacobian": (v, 1),
    }[op_name]


def _backward_args(name, op_name):
    """Valid arguments of torchlie::<key>_<op>_backward: the saved tensors and a gradient."""
    op = OPS[op_name]
    G = getattr(torchlie, name)
    fwd = getattr(torch.ops.torchlie, f"{G.info.key}_{op_name}").default
    args = _forward_args(name, op_name)
    with torch.no_grad():
        out = fwd(*args)
    if op.fused_backward:  # (inputs..., a gradient of each floating output)
        return tuple(args) + tuple(torch.linspace(-1, 1, o.numel(), dtype=F64).reshape(o.shape)
                                   for o in out if o.dtype.is_floating_point)
    grad = torch.linspace(-1, 1, out.numel(), dtype=F64).reshape(out.shape)
    if op.backward == "saves_output":
        return (args[0], out, grad)
    if op.backward == "inv":
        return (out, grad)
    if op.backward == "jacobian":
        return (args[0], grad, args[1])
    return tuple(args) + (grad,)


def _variants(t, is_gradient):
    """(label, replacement) operands that no op may accept in place of t."""
    shrunk = t[:2]
    grown = torch.cat([t, t], 0)
    out = [("shrunk", shrunk), ("grown", grown), ("int64", t.to(torch.int64)), ("zero_d", t.new_tensor(1.0))]
    if t.dim() >= 2:
        out.append(("trailing", t[..., :-1]))
    if not is_gradient:  # the saved tensors share one dtype (a gradient is converted)
        out.append(("float32", t.to(torch.float32)))
    return out


# the position of the incoming gradient among a backward op's arguments, by backward kind
_GRADIENT_INDEX = {"saves_output": 2, "inv": 1, "unary": 1, "binary": 2, "jacobian": 1}


def _cases():
    for name in GROUP_NAMES:
        for op_name, op in OPS.items():
            yield pytest.param(name, op_name, False, id=f"{name}-{op_name}")
            if op.backward is not None or op.fused_backward:
                yield pytest.param(name, op_name, True, id=f"{name}-{op_name}_backward")


def _target(name, op_name, backward):
    key = getattr(torchlie, name).info.key
    return getattr(torch.ops.torchlie, f"{key}_{op_name}{'_backward' if backward else ''}").default


@pytest.mark.parametrize("device", ["cpu", "meta"])
@pytest.mark.parametrize("name,op_name,backward", list(_cases()))
def test_every_operand_is_validated(name, op_name, backward, device):
    fn = _target(name, op_name, backward)
    args = _backward_args(name, op_name) if backward else _forward_args(name, op_name)
    args = tuple(a.to(device) if isinstance(a, torch.Tensor) else a for a in args)
    fn(*args)  # the valid call runs
    tensor_positions = [i for i, a in enumerate(args) if isinstance(a, torch.Tensor)]
    op = OPS[op_name]
    if not backward:
        grad_indices = ()
    elif op.fused_backward:  # the gradients follow the forward's inputs
        grad_indices = tuple(range(len(op.args), len(args)))
    else:
        grad_indices = (_GRADIENT_INDEX[op.backward],)
    for i in tensor_positions:
        is_gradient = i in grad_indices
        for label, bad in _variants(args[i], is_gradient):
            bad_args = args[:i] + (bad,) + args[i + 1:]
            # a lone forward operand may have any batch shape and floating dtype; a lone saved
            # tensor any floating dtype (the gradient is converted to it)
            saved = [j for j in tensor_positions if j not in grad_indices]
            if not backward and len(saved) == 1 and label in ("shrunk", "grown", "float32"):
                continue
            if backward and len(saved) == 1 and label == "float32":
                continue
            with pytest.raises((ValueError, TypeError)):
                fn(*bad_args)


def test_inv_backward_reads_no_gradient_past_its_end():
    X = torchlie.SE3.exp(torch.randn(8, 6, dtype=F64) * .3)
    big = torch.zeros(8, 4, 4, dtype=F64)
    big[2:] = 1e6
    with pytest.raises(ValueError, match=r"expected a gradient of shape \(8, 4, 4\), got \(2, 4, 4\)"):
        torch.ops.torchlie.se3_inv_backward(X, big[:2])
    with pytest.raises(ValueError):
        torch.ops.torchlie.se3_inv_backward(torch.zeros(1 << 21, 4, 4, dtype=F64), torch.zeros(2, 4, 4, dtype=F64))


def test_zero_d_gradient_is_a_value_error():
    v = torch.randn(3, 6, dtype=F64)
    X = torchlie.SE3.exp(v)
    with pytest.raises(ValueError, match="expected a gradient of shape"):
        torch.ops.torchlie.se3_log_backward(X, v, torch.tensor(1.0, dtype=F64))


@pytest.mark.parametrize("change", ["smaller", "dtype"])
def test_saved_tensor_hook_that_changes_a_saved_tensor_raises(change):
    X = torchlie.SE3.exp(torch.randn(8, 6, dtype=F64) * .3).requires_grad_(True)

    calls = []

    def unpack(t):  # changes the first saved tensor (X) only
        calls.append(t)
        if len(calls) > 1:
            return t
        return t[:2] if change == "smaller" else t.to(torch.float32)

    with torch.autograd.graph.saved_tensors_hooks(lambda t: t, unpack):
        y = torchlie.SE3.log(X)
    with pytest.raises((ValueError, TypeError)):
        y.sum().backward()


def test_jacobian_kind_out_of_range():
    v = torch.randn(3, 6, dtype=F64)
    for bad in (-1, len(JACOBIAN_KINDS)):
        with pytest.raises(ValueError, match="kind must be"):
            torch.ops.torchlie.se3_jacobian(v, bad)
        with pytest.raises(ValueError, match="kind must be"):
            torch.ops.torchlie.se3_jacobian_backward(v, torch.zeros(3, 6, 6, dtype=F64), bad)
