"""Check mode: validate group-element inputs (off by default, so the hot path pays one
module-attribute read).

    with torchlie.checking():
        torchlie.SE3.log(X)        # ValueError naming the first bad batch index and why
    torchlie.set_checking(True)    # the default of every thread

Like torch's grad mode, a ``checking()`` block applies to the thread that enters it; the default
that ``set_checking`` sets applies to every thread without a block of its own.
"""
from __future__ import annotations

import contextlib
import threading

import torch

from ._groups import GroupInfo


class _ThreadState(threading.local):
    override = None  # the innermost checking() block of this thread: True / False, or None


_state = _ThreadState()
_default = False
_lock = threading.Lock()
_blocks = 0  # checking() blocks active in any thread
# True when some thread may check: the default is on or a block is active. The routers read it
# first (one attribute read when check mode is off everywhere), then is_enabled().
enabled = False


def is_enabled() -> bool:
    """Whether check mode is on in the calling thread."""
    o = _state.override
    return _default if o is None else o


def _update():
    global enabled
    enabled = _default or _blocks > 0


def set_checking(flag: bool) -> None:
    """Enable/disable validation of group-element inputs for every thread (a thread's own
    ``checking()`` block takes precedence inside it)."""
    global _default
    with _lock:
        _default = bool(flag)
        _update()


@contextlib.contextmanager
def checking(flag: bool = True):
    """Context manager enabling (or disabling) check mode inside its block, in this thread."""
    global _blocks
    previous = _state.override
    _state.override = bool(flag)
    with _lock:
        _blocks += 1
        _update()
    try:
        yield
    finally:
        _state.override = previous
        with _lock:
            _blocks -= 1
            _update()


def default_atol(dtype):
    """The tolerance of the validity tests: the dtype's own rounding of a valid element passes
    (float16 / bfloat16: 8 units of their rounding, float32 1e-4, float64 1e-8)."""
    if dtype in (torch.float16, torch.bfloat16):
        return 8 * torch.finfo(dtype).eps
    return 1e-4 if dtype == torch.float32 else 1e-8


def validity(g: GroupInfo, X: torch.Tensor, atol=None):
    """(ok, reasons): ok a bool tensor over the batch; reasons a list of (name, bad-mask)."""
    Xd = X.detach().to(torch.float64) if X.dtype != torch.float64 else X.detach()
    atol = default_atol(X.dtype) if atol is None else atol
    n, r = g.matrix_size, g.rotation_block
    reasons = [("a non-finite entry", ~torch.isfinite(Xd).all(dim=(-2, -1)))]
    Xd = torch.nan_to_num(Xd)
    if r:
        R = Xd[..., :r, :r]
        eye = torch.eye(r, dtype=Xd.dtype, device=Xd.device)
        orth = (R.transpose(-1, -2) @ R - eye).abs().amax(dim=(-2, -1))
        reasons.append(("a non-orthogonal rotation block", orth > atol))
        reasons.append(("a rotation block with det != +1", (torch.linalg.det(R) - 1).abs() > atol))
    if g.determinant == "unit":
        reasons.append(("det != 1", (torch.linalg.det(Xd) - 1).abs() > atol * Xd.abs().amax(dim=(-2, -1)).clamp_min(1) ** 3))
    if g.determinant == "positive_linear":
        reasons.append(("a linear block with det <= 0", torch.linalg.det(Xd[..., :2, :2]) <= 0))
    if g.last_row != "none":
        last = Xd[..., n - 1, :]
        bad = last[..., : n - 1].abs().amax(dim=-1) > atol
        if g.last_row == "scale":
            bad = bad | (last[..., n - 1] <= 0)
            what = "a wrong structural last row (expected [0 ... 0 1/s], s > 0)"
        else:
            bad = bad | ((last[..., n - 1] - 1).abs() > atol)
            what = "a wrong structural last row (expected [0 ... 0 1])"
        reasons.append((what, bad))
    ok = torch.ones(X.shape[:-2], dtype=torch.bool, device=X.device)
    for _, bad in reasons:
        ok = ok & ~bad
    return ok, reasons


def check_elements(g: GroupInfo, op: str, X: torch.Tensor) -> None:
    if X.device.type == "meta" or X.dim() < 2 or X.shape[-1] != g.matrix_size or X.shape[-2] != g.matrix_size:
        return  # shape errors are reported by the op itself
    ok, reasons = validity(g, X)
    if bool(ok.all()):
        return
    # the first offending element in batch (row-major) order, with everything wrong with it
    first = tuple(int(i) for i in torch.nonzero(~ok)[0]) if ok.dim() else ()
    whats = [what for what, bad in reasons if bool(bad[first])]
    hint = ""
    if g.last_row == "scale" and _is_scaled_rotation_similarity(g, X[first]):
        hint = (f" (it looks like an [sR t; 0 1] similarity, the convention of lietorch / PyPose / "
                f"Umeyama: use {g.name}.from_srt; torchlie's elements are [R t; 0 1/s])")
    raise ValueError(f"{g.name}.{op}: input is not a valid {g.name} element at batch index {first}: "
                     f"it has {' and '.join(whats)}{hint}")


def _is_scaled_rotation_similarity(g: GroupInfo, M: torch.Tensor) -> bool:
    """Is M = [sR t; 0 1] with R a rotation and s > 0 (the other similarity convention)?"""
    M = M.detach().to(torch.float64)
    r, n = g.rotation_block, g.matrix_size
    A = M[:r, :r]
    det = torch.linalg.det(A)
    if not bool(torch.isfinite(M).all()) or float(det) <= 0:
        return False
    s = float(det) ** (1.0 / r)
    R = A / s
    eye = torch.eye(r, dtype=M.dtype)
    tol = 1e-6
    return (bool((R.T @ R - eye).abs().max() < tol) and bool(M[n - 1, : n - 1].abs().max() < tol)
            and abs(float(M[n - 1, n - 1]) - 1) < tol and abs(s - 1) > tol)
