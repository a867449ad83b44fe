"""The autocast policy of every group function and registered op.

Inside ``torch.autocast`` for the inputs' device, the floating inputs are brought to float32, or to
float64 when any of them is float64 (the widest of the two), and the group math runs with autocast
disabled for that device. Group math in float16 / bfloat16 loses the precision the structure needs
(orthogonality, unit determinant), so autocast's lower-precision dtype is never used; float64
inputs are never narrowed. The casts are ordinary ``Tensor.to`` calls, so gradients flow back to
each input's own dtype. Outside autocast nothing is cast (mixed dtypes raise as always).

``torch.library.register_autocast`` casts to one dtype and leaves float64 inputs alone, so a
float32 / float64 pair would still mismatch; the registered ops get the Python autocast kernels of
:func:`register_op_kernels` instead, with the same widest-dtype rule.
"""
from __future__ import annotations

import functools

import torch

# one C call, no arguments: False unless some device's autocast is on (the plain path's only cost)
any_enabled = torch._C._is_any_autocast_enabled

_F32, _F64 = torch.float32, torch.float64


def _device_type(args, kwargs):
    for a in args:
        if isinstance(a, torch.Tensor):
            return a.device.type
    for a in kwargs.values():
        if isinstance(a, torch.Tensor):
            return a.device.type
    return None


def active(device_type) -> bool:
    """Autocast is enabled for tensors of this device type (False for meta and other devices
    without autocast)."""
    return (device_type is not None and torch.amp.is_autocast_available(device_type)
            and torch.is_autocast_enabled(device_type))


def _is_float(a):
    return isinstance(a, torch.Tensor) and a.is_floating_point()


def widest(tensors) -> torch.dtype:
    """float64 if any of the floating tensors is float64, else float32."""
    return _F64 if any(t.dtype == _F64 for t in tensors if _is_float(t)) else _F32


def cast(args, dtype):
    return tuple(a.to(dtype) if _is_float(a) and a.dtype != dtype else a for a in args)


def call(fn, args, kwargs=None):
    """fn(*args, **kwargs) under the policy: the floating tensor arguments at the widest of float32
    and their own dtypes, autocast disabled for their device while fn runs; fn(*args, **kwargs)
    unchanged when autocast is off for that device."""
    kwargs = kwargs or {}
    dev = _device_type(args, kwargs)
    if not active(dev):
        return fn(*args, **kwargs)
    dtype = widest(tuple(args) + tuple(kwargs.values()))
    args = cast(args, dtype)
    kwargs = dict(zip(kwargs, cast(tuple(kwargs.values()), dtype)))
    with torch.autocast(dev, enabled=False):
        return fn(*args, **kwargs)


def policy(fn):
    """fn with the autocast policy (a group function that is not one routed op)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if any_enabled():
            return call(fn, args, kwargs)
        return fn(*args, **kwargs)

    return wrapper


def register_op_kernels(lib: torch.library.Library, qualnames):
    """The AutocastCPU kernels of the registered ops torchlie::<name>: the widest-dtype cast of the
    floating tensor arguments, then the op with the autocast key excluded (what
    torch.library.register_autocast does, with the policy's dtype instead of a fixed one)."""
    key = torch._C.DispatchKey.AutocastCPU
    for qualname in qualnames:
        op = getattr(torch.ops.torchlie, qualname.split("::")[1]).default

        def kernel(*args, op=op):
            dtype = widest(args)
            with torch._C._ExcludeDispatchKeyGuard(torch._C.DispatchKeySet(key)):
                return op(*cast(args, dtype))

        lib.impl(qualname.split("::")[1], kernel, "AutocastCPU")
