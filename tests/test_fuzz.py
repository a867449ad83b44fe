"""Property-based fuzzing of every op of every group (hypothesis, bounded example counts).

Over batch shapes (empty, 1, many, broadcastable pairs), memory layouts (transposed, expanded,
sliced, storage offset), dtypes, devices (meta) and value regimes (normal, huge, tiny,
denormal):

* never a crash;
* the result equals the contiguous float64 path run on the same (upcast) values: bitwise in
  float64; for float16/bfloat16/float32 it is that float64 result rounded to the input dtype
  (to 1 ulp): i.e. the work is done in float32-or-better and returned in the input dtype;
* gradients through non-contiguous inputs equal those of the contiguous path;
* meta tensors give the right output shapes and dtypes;
* wrong input raises the documented exception: ValueError naming the expected and the given
  shape, TypeError for non-floating dtypes and mixed dtypes, ValueError naming both shapes for
  non-broadcastable batches.
"""
from __future__ import annotations

import pytest
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import mutually_broadcastable_shapes

from conftest import API_ARGS, GROUP_NAMES, api_ops, group, method

# op -> argument kinds (conftest's table): the ops that dispatch one registered op, with
# Euclidean and homogeneous points: tangent (k,), element (n, n), point (d,), hpoint (n,)
OPS = {op: API_ARGS[op] for op in api_ops(derived=False)}
UNARY = [op for op, a in OPS.items() if len(a) == 1]
BINARY = [op for op, a in OPS.items() if len(a) == 2]
FLOATS = [torch.float64, torch.float32, torch.float16, torch.bfloat16]
LAYOUTS = ["contiguous", "transposed", "expanded", "sliced", "offset"]
REGIMES = ["normal", "huge", "tiny", "denormal"]

def fuzz(n):
    return settings(max_examples=n, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


_fn = method


def _trailing(G, kind):
    k, n, d = G.dof, G.matrix_size, G.point_dim
    return {"tangent": (k,), "element": (n, n), "point": (d,), "hpoint": (n,)}[kind]


def _scale(regime, dtype):
    fi = torch.finfo(dtype)
    return {
        "normal": 1.0,
        "huge": 1e3 if dtype == torch.float16 else 1e15,
        "tiny": 1e-4 if dtype == torch.float16 else 1e-20,
        "denormal": fi.tiny / 4,  # subnormal in the input dtype
    }[regime]


def _make(G, kind, batch, dtype, regime, gen):
    """A float64 tensor of values exactly representable in dtype."""
    tr = _trailing(G, kind)
    s = _scale(regime, dtype)
    if kind == "element":
        v = 0.5 * torch.randn(*batch, G.dof, generator=gen, dtype=torch.float64)
        X = G.exp(v)
        n = G.matrix_size
        if G.name in ("SE2", "Sim2", "Aff2", "SE3", "Sim3") and regime != "normal":
            X[..., : n - 1, n - 1] *= s  # huge / tiny / denormal translations
        t = X
    else:
        t = torch.randn(*batch, *tr, generator=gen, dtype=torch.float64)
        if kind == "point" and G.name == "SL3" and regime == "normal":
            t = 0.3 * t
        t = t * s
    return t.to(dtype).to(torch.float64)


def _layout(t, how, ntrail):
    """Same values, different strides / storage."""
    batch_dims = t.dim() - ntrail
    if how == "contiguous":
        return t.contiguous()
    if how == "transposed":
        if ntrail == 2:
            return t.transpose(-1, -2).contiguous().transpose(-1, -2)
        return t.movedim(-1, 0).contiguous().movedim(0, -1)
    if how == "expanded":
        if batch_dims == 0 or t.numel() == 0:
            return t
        idx = tuple(slice(0, 1) for _ in range(batch_dims))
        return t[idx].expand(t.shape)
    if how == "sliced":
        shape = list(t.shape)
        shape[0] *= 2
        big = torch.full(shape, float("nan"), dtype=t.dtype)
        big[::2] = t
        return big[::2]
    if how == "offset":
        flat = torch.cat([torch.full((3,), float("nan"), dtype=t.dtype), t.reshape(-1)])
        return flat[3:].view(t.shape)
    raise KeyError(how)


def _assert_matches(out, ref64, dtype, what):
    assert out.dtype == dtype, f"{what}: dtype {out.dtype}, expected {dtype}"
    assert out.shape == ref64.shape, f"{what}: shape {tuple(out.shape)}, expected {tuple(ref64.shape)}"
    assert out.device.type == "cpu"
    if dtype == torch.float64:
        torch.testing.assert_close(out, ref64, rtol=0, atol=0, equal_nan=True, msg=lambda m: f"{what}: {m}")
        return
    fi = torch.finfo(dtype)
    expected = ref64.to(dtype)
    torch.testing.assert_close(out.double(), expected.double(), rtol=fi.eps, atol=fi.tiny * fi.eps,
                               equal_nan=True, msg=lambda m: f"{what}: {m}")


group_names = st.sampled_from(GROUP_NAMES)
batch_shape = st.lists(st.sampled_from([0, 1, 2, 3, 5]), min_size=0, max_size=3).map(tuple)


@st.composite
def op_case(draw, ops=tuple(OPS)):
    name = draw(group_names)
    op = draw(st.sampled_from(list(ops)))
    G = group(name)
    if op.endswith("_h") and G.point_dim == G.matrix_size:
        op = op[:-2]
    kinds = OPS[op]
    if len(kinds) == 1:
        shapes = (draw(batch_shape),)
    else:
        shapes = draw(mutually_broadcastable_shapes(num_shapes=2, min_dims=0, max_dims=3, min_side=0,
                                                    max_side=4)).input_shapes
    layouts = tuple(draw(st.sampled_from(LAYOUTS)) for _ in kinds)
    return name, op, shapes, layouts


@fuzz(250)
@given(case=op_case(), dtype=st.sampled_from(FLOATS), regime=st.sampled_from(REGIMES),
       seed=st.integers(0, 2 ** 16))
def test_any_layout_dtype_and_magnitude_matches_float64_contiguous(case, dtype, regime, seed):
    name, op, shapes, layouts = case
    G = group(name)
    kinds = OPS[op]
    gen = torch.Generator().manual_seed(seed)
    vals = [_make(G, k, s, dtype, regime, gen) for k, s in zip(kinds, shapes)]
    args = [_layout(t.to(dtype), how, len(_trailing(G, k))) for t, how, k in zip(vals, layouts, kinds)]
    with torch.no_grad():
        out = _fn(G, op)(*args)
        ref64 = _fn(G, op)(*[a.to(torch.float64).contiguous() for a in args])
    _assert_matches(out, ref64, dtype, f"{name}.{op} shapes={shapes} layouts={layouts} {dtype} {regime}")


@fuzz(80)
@given(case=op_case(), dtype=st.sampled_from(FLOATS), seed=st.integers(0, 2 ** 16))
def test_gradients_through_any_layout_match_contiguous(case, dtype, seed):
    name, op, shapes, layouts = case
    G = group(name)
    kinds = OPS[op]
    gen = torch.Generator().manual_seed(seed)
    vals = [_make(G, k, s, dtype, "normal", gen).to(dtype) for k, s in zip(kinds, shapes)]

    def grads(xs):
        xs = [x.detach().requires_grad_(True) for x in xs]
        out = _fn(G, op)(*xs)
        w = torch.linspace(0.5, 1.5, out.numel(), dtype=out.dtype).reshape(out.shape)
        gs = torch.autograd.grad((out * w).sum(), xs, allow_unused=True)
        return out, [torch.zeros_like(x) if g is None else g for x, g in zip(xs, gs)]

    laid = [_layout(t, how, len(_trailing(G, k))) for t, how, k in zip(vals, layouts, kinds)]
    out, got = grads(laid)
    ref_out, ref = grads([t.contiguous() for t in laid])
    what = f"{name}.{op} shapes={shapes} layouts={layouts} {dtype}"
    torch.testing.assert_close(out, ref_out, rtol=0, atol=0, equal_nan=True, msg=lambda m: f"{what}: {m}")
    for i, (g, r) in enumerate(zip(got, ref)):
        assert g.shape == laid[i].shape, what
        assert g.dtype == dtype, what
        rtol = {torch.float64: 1e-12, torch.float32: 1e-5}.get(dtype, 2 * torch.finfo(dtype).eps)
        torch.testing.assert_close(g.double(), r.double(), rtol=rtol, atol=1e-300, equal_nan=True,
                                   msg=lambda m: f"{what} grad {i}: {m}")


@fuzz(120)
@given(case=op_case(), dtype=st.sampled_from(FLOATS))
def test_meta_tensors_give_the_right_shapes(case, dtype):
    name, op, shapes, _ = case
    G = group(name)
    kinds = OPS[op]
    gen = torch.Generator().manual_seed(0)
    cpu = [_make(G, k, s, dtype, "normal", gen).to(dtype) for k, s in zip(kinds, shapes)]
    meta = [torch.empty(t.shape, dtype=dtype, device="meta") for t in cpu]
    with torch.no_grad():
        out_cpu = _fn(G, op)(*cpu)
        out_meta = _fn(G, op)(*meta)
    assert out_meta.device.type == "meta"
    assert out_meta.shape == out_cpu.shape and out_meta.dtype == out_cpu.dtype == dtype
    # and with autograd recording
    if dtype in (torch.float32, torch.float64):
        out_meta_g = _fn(G, op)(*[m.requires_grad_(True) for m in meta])
        assert out_meta_g.shape == out_cpu.shape and out_meta_g.requires_grad


# ------------------------------------------------------------------------------------------
# wrong input
# ------------------------------------------------------------------------------------------
def _shape_str(shape):
    s = tuple(shape)
    return "(" + ", ".join(str(x) for x in s) + ("," if len(s) == 1 else "") + ")"


def _expected_shape_text(G, kind):
    k, n, d = G.dof, G.matrix_size, G.point_dim
    if kind == "tangent":
        return [f"(..., {k})"]
    if kind == "element":
        return [f"(..., {n}, {n})"]
    return [f"(..., {d})"] + ([f"(..., {n})"] if d != n else [])


@st.composite
def wrong_shape_case(draw):
    name = draw(group_names)
    op = draw(st.sampled_from([o for o in OPS if not o.endswith("_h")]))
    G = group(name)
    kinds = OPS[op]
    which = draw(st.integers(0, len(kinds) - 1))
    batch = draw(st.lists(st.integers(0, 3), max_size=2).map(tuple))
    shapes = []
    for i, kind in enumerate(kinds):
        tr = _trailing(G, kind)
        if i == which:
            valid = {G.point_dim, G.matrix_size} if kind == "point" else {tr[-1]}
            bad = draw(st.integers(0, 9).filter(lambda x: x not in valid))
            n = G.matrix_size
            if kind == "element":
                style = draw(st.sampled_from(["last", "first", "vector", "scalar"]))
                shapes.append({"last": batch + (n, bad), "first": batch + (bad, n), "vector": (n,),
                               "scalar": ()}[style])
            else:
                shapes.append(draw(st.sampled_from([batch + (bad,), ()])))
        else:
            shapes.append(batch + tr)
    device = draw(st.sampled_from(["cpu", "meta"]))
    grad = draw(st.booleans())
    return name, op, which, shapes, device, grad


@fuzz(200)
@given(case=wrong_shape_case())
def test_wrong_shape_raises_value_error_naming_the_expected_shape(case):
    name, op, which, shapes, device, grad = case
    G = group(name)
    kinds = OPS[op]
    args = [torch.zeros(s, dtype=torch.float64, device=device, requires_grad=grad) for s in shapes]
    with pytest.raises(ValueError) as ei:
        _fn(G, op)(*args)
    msg = str(ei.value)
    assert msg.startswith(f"{name}."), msg
    assert any(t in msg for t in _expected_shape_text(G, kinds[which])), msg
    assert f"got {_shape_str(shapes[which])}" in msg, msg


NON_FLOATING = [torch.int8, torch.uint8, torch.int16, torch.int32, torch.int64, torch.bool,
                torch.complex64, torch.complex128]


@fuzz(120)
@given(name=group_names, op=st.sampled_from([o for o in OPS if not o.endswith("_h")]),
       bad=st.sampled_from(NON_FLOATING), which=st.integers(0, 1), device=st.sampled_from(["cpu", "meta"]))
def test_non_floating_dtype_raises_type_error(name, op, bad, which, device):
    G = group(name)
    kinds = OPS[op]
    which = min(which, len(kinds) - 1)
    args = []
    for i, kind in enumerate(kinds):
        dt = bad if i == which else torch.float64
        args.append(torch.zeros((2,) + _trailing(G, kind), dtype=dt, device=device))
    with pytest.raises(TypeError) as ei:
        _fn(G, op)(*args)
    assert str(ei.value).startswith(f"{name}."), str(ei.value)


@fuzz(80)
@given(name=group_names, op=st.sampled_from([o for o in BINARY if not o.endswith("_h")]),
       dts=st.permutations(FLOATS).map(lambda p: p[:2]), device=st.sampled_from(["cpu", "meta"]))
def test_mixed_dtypes_raise_type_error(name, op, dts, device):
    G = group(name)
    args = [torch.zeros((2,) + _trailing(G, k), dtype=dt, device=device) for k, dt in zip(OPS[op], dts)]
    with pytest.raises(TypeError, match="same dtype"):
        _fn(G, op)(*args)


@fuzz(80)
@given(name=group_names, op=st.sampled_from([o for o in BINARY if not o.endswith("_h")]),
       a=st.integers(2, 4), b=st.integers(2, 4), device=st.sampled_from(["cpu", "meta"]))
def test_non_broadcastable_batches_raise_value_error_naming_both(name, op, a, b, device):
    assume(a != b)
    G = group(name)
    s0 = (a,) + _trailing(G, OPS[op][0])
    s1 = (b,) + _trailing(G, OPS[op][1])
    args = [torch.zeros(s0, dtype=torch.float64, device=device), torch.zeros(s1, dtype=torch.float64, device=device)]
    with pytest.raises(ValueError) as ei:
        _fn(G, op)(*args)
    msg = str(ei.value)
    assert "broadcast" in msg and _shape_str(s0) in msg and _shape_str(s1) in msg, msg


def test_float16_and_bfloat16_are_computed_in_float32_or_better():
    """Every op on ordinary float16/bfloat16 inputs returns the input dtype and equals the
    float64 result of the same values rounded to that dtype (to 1 ulp), on a fixed grid of
    tangents whose exp needs more precision than the input dtype carries (small angles: the
    1 - cos terms are far below the dtype's resolution near 1)."""
    for dtype in (torch.float16, torch.bfloat16):
        for name in GROUP_NAMES:
            G = group(name)
            for scale in (2.0 ** -6, 2.0 ** -3, 0.75):
                v = (torch.linspace(-1, 1, G.dof, dtype=torch.float64) * scale).to(dtype)
                for op in ("exp", "jl", "jr_inv"):
                    out = getattr(G, op)(v)
                    assert out.dtype == dtype
                    _assert_matches(out, getattr(G, op)(v.double()), dtype, f"{name}.{op}({v.tolist()})")
                X = G.exp(v.double()).to(dtype)
                for op in ("log", "inv", "adjoint"):
                    out = getattr(G, op)(X)
                    _assert_matches(out, getattr(G, op)(X.double()), dtype, f"{name}.{op}")
