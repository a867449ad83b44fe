"""Input validation, NaN isolation and meta tensors."""
from __future__ import annotations

import re

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import API_ARGS, DIMS, GROUP_NAMES, api_ops, call, group, make_input, op_params

F64 = torch.float64

# every public op of conftest's table with Euclidean points, hat, vee, project and is_valid
# (vee and project are given group elements: matrices of the right shape)
OPS = api_ops(homogeneous=False, python=("hat", "vee", "project", "is_valid"))
BINARY = [o for o in OPS if len(API_ARGS[o]) == 2]


def _kinds(op):
    return ["element" if kind == "matrix" else kind for kind in API_ARGS[op]]


def _make(name, kind, batch=(3,), dtype=F64, device="cpu", seed=0):
    return make_input(name, kind, batch, scale=0.5, seed=seed).to(dtype=dtype, device=device)


def _shape_str(shape):
    return "(..., " + ", ".join(str(s) for s in shape) + ")"


# --------------------------------------------------------------------------------------
# shapes
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name,op", op_params(OPS))
def test_wrong_trailing_shape(name, op):
    G = group(name)
    k, n, d = DIMS[name]
    kinds = _kinds(op)
    for i, kind in enumerate(kinds):
        args = [_make(name, kd, seed=j) for j, kd in enumerate(kinds)]
        if kind == "tangent":
            bad, expected = torch.zeros(5, k + 1, dtype=F64), _shape_str((k,))
        elif kind == "element":
            bad, expected = torch.zeros(5, n + 1, n + 1, dtype=F64), _shape_str((n, n))
        else:  # points: neither d nor n (the homogeneous size)
            bad, expected = torch.zeros(5, n + 1, dtype=F64), _shape_str((d,))
        args[i] = bad
        with pytest.raises(ValueError) as ei:
            call(G, op, *args)
        msg = str(ei.value)
        assert expected in msg, f"message should name the expected shape {expected}: {msg!r}"
        assert str(tuple(bad.shape)) in msg, f"message should name the shape given: {msg!r}"
    # a flattened matrix where a matrix is expected is rejected
    if kinds[0] == "element":
        with pytest.raises(ValueError):
            call(G, op, torch.zeros(3, n * n, dtype=F64), *[_make(name, kd) for kd in kinds[1:]])


def test_error_message_example_from_design():
    with pytest.raises(ValueError, match=re.escape("expected a tangent of shape (..., 6)")) as ei:
        group("SE3").exp(torch.zeros(5, 7))
    assert "(5, 7)" in str(ei.value)
    assert "SE3" in str(ei.value)


@pytest.mark.parametrize("name,op", op_params(BINARY))
def test_non_broadcastable_batch_shapes(name, op):
    G = group(name)
    kinds = _kinds(op)
    a = _make(name, kinds[0], batch=(2,))
    b = _make(name, kinds[1], batch=(3,), seed=1)
    with pytest.raises(ValueError) as ei:
        call(G, op, a, b)
    msg = str(ei.value)
    assert "(2" in msg and "(3" in msg, f"message should name both shapes: {msg!r}"


# --------------------------------------------------------------------------------------
# dtypes and devices
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", [torch.int64, torch.int32, torch.bool, torch.complex128])
@pytest.mark.parametrize("name,op", op_params(OPS))
def test_non_floating_dtype_is_type_error(name, op, dtype):
    G = group(name)
    kinds = _kinds(op)
    for i in range(len(kinds)):
        args = [_make(name, kd, seed=j) for j, kd in enumerate(kinds)]
        args[i] = args[i].round().to(dtype) if dtype != torch.complex128 else args[i].to(dtype)
        with pytest.raises(TypeError):
            call(G, op, *args)


@pytest.mark.parametrize("name,op", op_params(BINARY))
def test_mixed_dtypes_is_type_error(name, op):
    G = group(name)
    kinds = _kinds(op)
    a = _make(name, kinds[0], dtype=torch.float32)
    b = _make(name, kinds[1], dtype=F64, seed=1)
    with pytest.raises(TypeError):
        call(G, op, a, b)
    with pytest.raises(TypeError):
        call(G, op, a.double(), b.float())


@pytest.mark.parametrize("name,op", op_params(BINARY))
def test_mixed_devices_error(name, op):
    G = group(name)
    kinds = _kinds(op)
    a = _make(name, kinds[0])
    b = _make(name, kinds[1], seed=1)
    for x, y in ((a, b.to("meta")), (a.to("meta"), b)):
        with pytest.raises((ValueError, TypeError)) as ei:
            call(G, op, x, y)
        msg = str(ei.value).lower()
        assert "device" in msg and "cpu" in msg and "meta" in msg, (
            f"mixed-device message should say which devices: {ei.value!r}")


# --------------------------------------------------------------------------------------
# NaN isolation
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name,op", op_params([o for o in OPS if o != "is_valid"]))
def test_nan_only_in_that_element(name, op):
    G = group(name)
    kinds = _kinds(op)
    clean = [_make(name, kd, batch=(4,), seed=j) for j, kd in enumerate(kinds)]
    ref = call(G, op, *clean)
    for i in range(len(kinds)):
        args = [a.clone() for a in clean]
        args[i][2] = float("nan")
        out = call(G, op, *args)
        keep = [0, 1, 3]
        torch.testing.assert_close(out[keep], ref[keep], rtol=1e-14, atol=1e-15)
        if name == "SO2" and (op in ("jl", "jr", "jl_inv", "jr_inv", "adjoint")
                              or (op.startswith("adjoint_") and i == 0)):
            continue  # these are constant in that argument for the commutative SO2
        assert torch.isnan(out[2]).any(), f"{name}.{op}: NaN input element gave {out[2]}"


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_is_valid_nan_is_false(name):
    G = group(name)
    X = _make(name, "element", batch=(3,))
    X[1, 0, 0] = float("nan")
    ok = G.is_valid(X)
    assert ok.tolist() == [True, False, True]


# --------------------------------------------------------------------------------------
# meta tensors
# --------------------------------------------------------------------------------------
def _expected_shape(name, op, batch):
    k, n, d = DIMS[name]
    return batch + {
        "exp": (n, n), "log": (k,), "inv": (n, n), "compose": (n, n), "act": (d,),
        "adjoint": (k, k), "adjoint_apply": (k,), "adjoint_transpose_apply": (k,),
        "act_jacobian": (d, k), "interpolate": (n, n), "retract": (n, n),
        "jl": (k, k), "jr": (k, k), "jl_inv": (k, k), "jr_inv": (k, k), "hat": (n, n),
        "vee": (k,), "project": (n, n), "is_valid": (),
    }[op]


@pytest.mark.parametrize("name,op", op_params(OPS))
def test_meta_tensors_give_output_shapes(name, op):
    G = group(name)
    k, n, d = DIMS[name]
    sizes = {"tangent": (k,), "element": (n, n), "point": (d,)}
    kinds = _kinds(op)
    args = [torch.empty((2, 5) + sizes[kd], dtype=torch.float32, device="meta") for kd in kinds]
    out = call(G, op, *args)
    assert out.device.type == "meta"
    assert tuple(out.shape) == _expected_shape(name, op, (2, 5))
    if op != "is_valid":
        assert out.dtype == torch.float32
    else:
        assert out.dtype == torch.bool
    # broadcasting on meta
    if len(kinds) == 2:
        a = torch.empty((2, 1) + sizes[kinds[0]], device="meta")
        b = torch.empty((1, 7) + sizes[kinds[1]], device="meta")
        assert tuple(call(G, op, a, b).shape) == _expected_shape(name, op, (2, 7))


@settings(max_examples=400, deadline=None)
@given(st.lists(st.lists(st.integers(0, 3), max_size=4), min_size=1, max_size=4))
def test_broadcast_shapes_is_torchs(shapes):
    """torchlie's pure-Python broadcast_shapes (the batch shapes of the multi-operand functions)
    against torch.broadcast_shapes: the same shape, or a RuntimeError where torch raises one."""
    from torchlie._ops import broadcast_shapes
    try:
        expected = torch.broadcast_shapes(*shapes)
    except RuntimeError:
        with pytest.raises(RuntimeError):
            broadcast_shapes(*shapes)
        return
    got = broadcast_shapes(*shapes)
    assert type(got) is torch.Size and got == expected
