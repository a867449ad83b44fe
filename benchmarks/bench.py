#!/usr/bin/env python
r"""torchlie CPU benchmark against what a user would pick instead.

    python benchmarks/bench.py                  # full run; report in a fresh folder (printed)
    python benchmarks/bench.py --quick          # < 1 min smoke run (fewer sizes / ops / repeats)
    python benchmarks/bench.py --quick --out /tmp/bench     # report into a given folder
    python benchmarks/bench.py --update-docs    # full run, also writes docs/benchmarks.md + .png

The report folder (--out DIR, default a new temporary folder) receives benchmarks.md,
benchmarks.png and results.json (every grid row with its times, torchlie / floor, the speed-up
over the fastest peer and whether it meets the target). Only a full run with --update-docs
writes docs/benchmarks.md and docs/benchmarks.png.

Everything runs in one process on the same inputs, with torch's default thread count
(except the explicit thread-scaling section). Each number is the median over repeats of the
wall time of one call, after warm-up; tiny calls are looped so that one sample lasts at least
1 ms (0.2 ms with --quick). "fwd" runs under torch.no_grad() (inputs without requires_grad) for every
library; "fwd+bwd" is forward plus the gradient of sum(output * W) with fixed random weights W
w.r.t. every differentiable input, computed as torch.autograd.grad(output, inputs,
grad_outputs=W) (the same vector-Jacobian product, without the output-sized temporaries of
forming the scalar).

Every grid row reports torchlie / floor (its time over the row's copy floor) and the speed-up
over the fastest peer measured in the same run. The rows at the target batch size (262144, or
the largest size run if smaller) are checked against the target (benchmarks/bench_report.py):
>= 10x the fastest measured peer, or torchlie / floor <= 2x (fwd), 4x (fwd+bwd), 20x (SL3 and
Aff2 log); a summary line counts the rows that meet it and lists those that miss.

Peers are found by importing them; one that is not importable shows "not installed" in its
column (and one that fails otherwise "n/a", with the reason in a footnote):
  * Theseus' torchlie, imported as `theseus_torchlie`. Its PyPI package is also named
    `torchlie`, so it is unpacked under that other name into a folder of your choice (not
    site-packages' `torchlie`), its two absolute `torchlie.` imports renamed:
      pip download --no-deps --only-binary :all: torchlie==0.1.0 -d /tmp/theseus-whl
      python -m zipfile -e /tmp/theseus-whl/torchlie-0.1.0-py3-none-any.whl /tmp/theseus-whl/x
      mkdir -p ~/bench-peers && mv /tmp/theseus-whl/x/torchlie ~/bench-peers/theseus_torchlie
      sed -i 's/\bfrom torchlie\b/from theseus_torchlie/' ~/bench-peers/theseus_torchlie/functional/*.py
    then put the folder on the path: PYTHONPATH=~/bench-peers, or --theseus-path ~/bench-peers.
  * kornia.geometry.liegroup (So2, Se2, So3, Se3), PyPose (so3/se3/sim3 Exp, Log, @, Act):
    pip install ".[bench]",
  * torch: torch.linalg.matrix_exp(hat(v)) for every exp; X @ Y, R p + t and the hand-written
    [I, -(Xp)^] for compose / act / act_jacobian,
  * scipy.linalg.logm in a Python loop (log, every group) and cv2.Rodrigues in a loop (SO3 exp):
    measured only for B <= --loop-max, extrapolated linearly per element above (marked "~").
"""
from __future__ import annotations

import argparse
import contextlib
import datetime
import gc
import importlib
import json
import math
import os
import pathlib
import platform
import shutil
import statistics
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from typing import Callable, Dict, List, Optional

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

# Python-loop peers (scipy logm on 3x3 / 4x4 matrices) gain nothing from BLAS threads and, on a
# busy machine, lose 10x to OpenBLAS thread hand-offs: keep numpy's BLAS single-threaded.
# (torch does not use numpy's OpenBLAS, so this does not change torch's threads.)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import numpy as np  # noqa: E402
import torch  # noqa: E402

import torchlie  # noqa: E402  (ours, from the repository)

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import bench_report  # noqa: E402  (the target criterion, benchmarks/bench_report.py)

TARGET_B = 262144     # the batch size the target is checked at (the largest run below it if absent)
IN_CACHE_B = 4096     # the largest batch whose operands stay in cache (the target table's "in cache" column)
TARGET_CALL_S = 2.0   # at that size a peer is skipped as slow only above this (also with --quick)

warnings.filterwarnings("ignore")

# ----------------------------------------------------------------------------------------------
# peers
# ----------------------------------------------------------------------------------------------
PEER_ERR: Dict[str, str] = {}     # column -> why the peer is unavailable
PEER_MISSING: set = set()         # columns whose module is not installed
kornia_lg = pp = theseus = cv2 = scipy_linalg = None


def unavailable(col: str, why: str, notes) -> str:
    """The cell of a peer that could not be run: "not installed" or "n/a", with a footnote."""
    return ("not installed" if col in PEER_MISSING else "n/a") + notes.ref(f"{col}: {why}")


def _short(e: BaseException, n=160) -> str:
    s = f"{type(e).__name__}: {e}".replace("\n", " ").replace("|", "/")
    return s if len(s) <= n else s[: n - 3] + "..."


THESEUS_RECIPE = ("the module theseus_torchlie; its install recipe is in `python benchmarks/bench.py --help` "
                  "and CONTRIBUTING.md, Benchmarks")
INSTALL_HINT = {"Theseus": THESEUS_RECIPE, "kornia": "pip install kornia", "PyPose": "pip install pypose",
                "cv2 loop": "pip install opencv-python-headless", "scipy loop": "pip install scipy"}


def _import_failure(col: str, top: str, e: BaseException) -> str:
    """Records why peer `col` (top-level module `top`) is unavailable; "not installed" when the
    module itself is not importable, "import failed: ..." when it is there but fails."""
    if isinstance(e, ModuleNotFoundError) and e.name == top:
        PEER_MISSING.add(col)
        PEER_ERR[col] = f"not installed ({INSTALL_HINT[col]})."
    else:
        PEER_ERR[col] = "import failed: " + _short(e)
    return PEER_ERR[col]


def load_theseus(path: Optional[str] = None):
    """Theseus' torchlie, imported as `theseus_torchlie` (from `path` first when given).

    Its PyPI package is named `torchlie` like ours; installed under the other name (the recipe
    in the module docstring) it is an ordinary package beside ours. Checked afterwards: it is
    Theseus' functional API, and importing it left our `torchlie` in place."""
    if path:
        sys.path.insert(0, os.path.abspath(os.path.expanduser(path)))
    try:
        mod = importlib.import_module("theseus_torchlie")
        importlib.import_module("theseus_torchlie.functional")
    except ModuleNotFoundError as e:
        if e.name and (e.name == "torchlie" or e.name.startswith("torchlie.")):
            raise ImportError(f"its absolute imports still name torchlie ({_short(e)}); "
                              "rename them as in the recipe") from e
        raise
    finally:
        if path:
            sys.path.pop(0)
    if not all(hasattr(mod.functional, g) for g in ("SE3", "SO3")):
        raise ImportError(f"{mod.__file__} has no functional.SE3 / functional.SO3: not Theseus' torchlie")
    assert sys.modules["torchlie"] is torchlie
    return mod


def import_pypose():
    """pypose, imported on a torch without torch.jit.script (which pypose 0.9.5 applies to one
    sparse-matrix helper at import; no benchmarked call reaches it): the decorator as the
    identity there."""
    if not hasattr(torch.jit, "script"):
        torch.jit.script = lambda fn: fn
    import pypose
    return pypose


def load_peers(theseus_path: Optional[str] = None):
    global kornia_lg, pp, theseus, cv2, scipy_linalg
    try:
        import kornia
        import kornia.geometry.liegroup as kl
        from kornia.geometry.quaternion import Quaternion
        kl.Quaternion = Quaternion
        kl.version = kornia.__version__
        kornia_lg = kl
    except Exception as e:  # pragma: no cover - depends on the environment
        _import_failure("kornia", "kornia", e)
    try:
        pp = import_pypose()
    except Exception as e:
        _import_failure("PyPose", "pypose", e)
    try:
        theseus = load_theseus(theseus_path)
    except Exception as e:
        _import_failure("Theseus", "theseus_torchlie", e)
    try:
        import cv2 as _cv2
        cv2 = _cv2
    except Exception as e:
        _import_failure("cv2 loop", "cv2", e)
    try:
        import scipy
        import scipy.linalg as sl
        sl.version = scipy.__version__
        scipy_linalg = sl
    except Exception as e:
        _import_failure("scipy loop", "scipy", e)


COLUMNS = ["torchlie", "Theseus", "kornia", "PyPose", "torch", "scipy loop", "cv2 loop"]
PEERS = COLUMNS[1:]

# ----------------------------------------------------------------------------------------------
# ops and inputs
# ----------------------------------------------------------------------------------------------
G = {g.name: g for g in torchlie.ALL_GROUPS}


@dataclass(frozen=True)
class Spec:
    op: str        # exp | log | compose | act | act_jacobian
    group: str

    @property
    def G(self):
        return G[self.group]

    @property
    def key(self):
        return f"{self.op}/{self.group}"

    def traffic(self):
        """(read, written) elements per batch element of the forward op."""
        g = self.G
        k, n, d = g.dof, g.matrix_size, g.point_dim
        return {"exp": (k, n * n), "log": (n * n, k), "compose": (2 * n * n, n * n),
                "act": (n * n + d, d), "act_jacobian": (n * n + d, d * k)}[self.op]


def floor_copy(spec: "Spec", mode: str, B: int, dtype):
    """The copy floor: a callable that copies a tensor into a resident buffer of its size, reading
    and writing as many elements as the op moves (its reads + writes, twice for fwd+bwd), i.e.
    half of those each, rounded up. ``copy_`` into a buffer allocated once, not ``clone()``: a
    fresh 32 MiB+ allocation page-faults on every call and would inflate the floor."""
    R, W = spec.traffic()
    moved = (R + W) * (2 if mode == "fwd+bwd" else 1) * B
    src = torch.empty(max(1, (moved + 1) // 2), dtype=dtype).normal_()
    dst = torch.empty_like(src)
    dst.copy_(src)  # resident: its pages are touched before timing
    return lambda: dst.copy_(src)


ALL_GROUP_NAMES = ["SO2", "SE2", "Sim2", "Aff2", "SL3", "SO3", "SE3", "Sim3"]


def make_inputs(spec: Spec, B: int, dtype, seed=0):
    """Base inputs in torchlie's form (tangents, matrices, points), generated in float64."""
    gen = torch.Generator().manual_seed(seed)
    g = spec.G
    scale = 0.4   # rotation angles mostly < 1.5 rad, scales / shears well conditioned

    def tangent():
        return torch.randn(B, g.dof, generator=gen, dtype=torch.float64) * scale

    def element():
        return g.exp(tangent())

    out = {}
    if spec.op == "exp":
        out["v"] = tangent()
    elif spec.op == "log":
        out["X"] = element()
    elif spec.op == "compose":
        out["X"], out["Y"] = element(), element()
    else:
        out["X"] = element()
        out["p"] = torch.randn(B, g.point_dim, generator=gen, dtype=torch.float64)
    return {k: v.to(dtype).contiguous() for k, v in out.items()}


def _leaf(t, rg):
    t = t.detach().clone()
    return t.requires_grad_() if rg and (t.is_floating_point() or t.is_complex()) else t


@dataclass
class Impl:
    """build(inp, rg) -> (run, leaves). run() -> output (tensor / tuple / peer object);
    leaves: name -> tensor to differentiate (names of base inputs when the impl consumes the
    base tensor itself, '_'-prefixed for native copies). to_common(out) -> tensor in torchlie's
    form (for the numerical check); ref_map(torchlie_out) optionally maps torchlie's output
    onto the peer's convention instead."""
    build: Callable
    to_common: Callable = None
    ref_map: Callable = None
    grad: bool = True
    loop: bool = False
    note: str = ""


def _skew(q):
    x, y, z = q.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], -1).unflatten(-1, (3, 3))


def _pad34(M):   # Theseus (..., 3, 4) -> (..., 4, 4)
    bottom = torch.zeros(M.shape[:-2] + (1, 4), dtype=M.dtype)
    bottom[..., 0, 3] = 1
    return torch.cat([M, bottom], -2)


def torchlie_impl(spec: Spec) -> Impl:
    g = spec.G
    fn = getattr(g, spec.op)

    def build(inp, rg):
        leaves = {k: _leaf(v, rg) for k, v in inp.items()}
        args = list(leaves.values())
        return (lambda: fn(*args)), leaves
    return Impl(build)


def peer_impls(spec: Spec) -> Dict[str, object]:
    """column -> Impl, or a string (why n/a). Columns absent from the dict: not applicable."""
    op, name, g = spec.op, spec.group, spec.G
    res: Dict[str, object] = {}

    # ---------------- torch
    if op == "exp":
        def build(inp, rg):
            v = _leaf(inp["v"], rg)
            gens = g.generators(dtype=v.dtype)
            return (lambda: torch.linalg.matrix_exp(torch.einsum("...k,kij->...ij", v, gens))), {"v": v}
        res["torch"] = Impl(build, note="torch: torch.linalg.matrix_exp(einsum(v, generators)).")
    elif name == "SE3" and op == "compose":
        def build(inp, rg):
            X, Y = _leaf(inp["X"], rg), _leaf(inp["Y"], rg)
            return (lambda: X @ Y), {"X": X, "Y": Y}
        res["torch"] = Impl(build, note="torch: X @ Y.")
    elif name == "SE3" and op in ("act", "act_jacobian"):
        def build(inp, rg):
            X, p = _leaf(inp["X"], rg), _leaf(inp["p"], rg)

            def act():
                return (X[..., :3, :3] @ p[..., None])[..., 0] + X[..., :3, 3]
            if op == "act":
                return act, {"X": X, "p": p}

            def jac():
                q = act()
                eye = torch.eye(3, dtype=q.dtype).expand(q.shape[:-1] + (3, 3))
                return torch.cat([eye, -_skew(q)], -1)
            return jac, {"X": X, "p": p}
        res["torch"] = Impl(build, note="torch: R p + t, and [I, -(R p + t)^] for act_jacobian (hand-written).")

    # ---------------- scipy logm loop / cv2 Rodrigues loop
    if op == "log":
        if scipy_linalg is None:
            res["scipy loop"] = PEER_ERR.get("scipy loop", "scipy missing")
        else:
            def build(inp, rg):
                Xn = inp["X"].numpy()
                gens = g.generators(dtype=torch.float64).numpy()
                norms = (gens * gens).sum((1, 2))
                logm = scipy_linalg.logm

                def run():
                    L = np.stack([np.real(logm(m)) for m in Xn])
                    return torch.from_numpy(np.einsum("bij,kij->bk", L, gens) / norms)
                return run, {}
            res["scipy loop"] = Impl(build, grad=False, loop=True,
                                     note="scipy loop: [vee(scipy.linalg.logm(X_b)) for b] on numpy, forward only.")
    if op == "exp" and name == "SO3":
        if cv2 is None:
            res["cv2 loop"] = PEER_ERR.get("cv2 loop", "cv2 missing")
        else:
            def build(inp, rg):
                vn = inp["v"].numpy()
                rod = cv2.Rodrigues

                def run():
                    return torch.from_numpy(np.stack([rod(r)[0] for r in vn]))
                return run, {}
            res["cv2 loop"] = Impl(build, grad=False, loop=True,
                                   note="cv2 loop: [cv2.Rodrigues(v_b)[0] for b] on numpy, forward only.")

    # ---------------- kornia
    if name in ("SO2", "SE2", "SO3", "SE3") and op in ("exp", "log") or (name == "SE3" and op in ("compose", "act")):
        if kornia_lg is None:
            res["kornia"] = PEER_ERR.get("kornia", "kornia missing")
        else:
            K = kornia_lg
            cls = {"SO2": K.So2, "SE2": K.Se2, "SO3": K.So3, "SE3": K.Se3}[name]

            def k_native(X, rg, tag):
                """kornia object from matrices (not timed) with fresh leaf tensors."""
                with torch.no_grad():
                    o = cls.from_matrix(X)
                if name == "SO2":
                    z = _leaf(o.z, rg)
                    return K.So2(z), {"_z" + tag: z}
                if name == "SE2":
                    z, t = _leaf(o.r.z, rg), _leaf(o.t, rg)
                    return K.Se2(K.So2(z), t), {"_z" + tag: z, "_t" + tag: t}
                if name == "SO3":
                    q = _leaf(o.q.data, rg)
                    return K.So3(K.Quaternion(q)), {"_q" + tag: q}
                q, t = _leaf(o.r.q.data, rg), _leaf(o.t, rg)
                return K.Se3(K.So3(K.Quaternion(q)), t), {"_q" + tag: q, "_t" + tag: t}

            if op == "exp":
                def build(inp, rg):
                    v = _leaf(inp["v"], rg)
                    if name == "SO2":
                        return (lambda: K.So2.exp(v[..., 0]).matrix()), {"v": v}
                    return (lambda: cls.exp(v).matrix()), {"v": v}
                res["kornia"] = Impl(build)
            elif op == "log":
                def build(inp, rg):
                    o, leaves = k_native(inp["X"], rg, "X")
                    if name == "SO2":
                        return (lambda: o.log()[..., None]), leaves
                    return o.log, leaves
                res["kornia"] = Impl(build)
            elif op == "compose":
                def build(inp, rg):
                    a, la = k_native(inp["X"], rg, "X")
                    b, lb = k_native(inp["Y"], rg, "Y")

                    def run():
                        c = a * b
                        return c.r.q.data, c.t
                    return run, {**la, **lb}
                res["kornia"] = Impl(build, to_common=lambda out: kornia_lg.Se3(
                    kornia_lg.So3(kornia_lg.Quaternion(out[0])), out[1]).matrix())
            else:  # act
                def build(inp, rg):
                    a, la = k_native(inp["X"], rg, "X")
                    p = _leaf(inp["p"], rg)
                    return (lambda: a * p), {**la, "p": p}
                res["kornia"] = Impl(build)

    # ---------------- PyPose
    if name in ("SO3", "SE3", "Sim3") and op in ("exp", "log") or (name == "SE3" and op in ("compose", "act")):
        if pp is None:
            res["PyPose"] = PEER_ERR.get("PyPose", "pypose missing")
        else:
            alg = {"SO3": pp.so3, "SE3": pp.se3, "Sim3": pp.sim3}[name]
            mat2 = {"SO3": pp.mat2SO3, "SE3": pp.mat2SE3, "Sim3": pp.mat2Sim3}[name]

            def pp_native(X, rg):
                with torch.no_grad():
                    Xn = X / X[..., 3:, 3:] if name == "Sim3" else X
                    o = mat2(Xn).tensor().clone()
                lt = {"SO3": pp.SO3, "SE3": pp.SE3, "Sim3": pp.Sim3}[name](o)
                if rg:
                    lt.requires_grad_(True)
                return lt

            if op == "exp":
                def build(inp, rg):
                    v = _leaf(inp["v"], rg)
                    return (lambda: alg(v).Exp().matrix()), {"v": v}
                # PyPose's Sim3 matrix is [sR, st; 0, 1] = e^lambda * torchlie's [R, t; 0, e^-lambda]
                ref_map = (lambda X: X / X[..., 3:, 3:]) if name == "Sim3" else None
                res["PyPose"] = Impl(build, ref_map=ref_map,
                                     note="PyPose Sim3: its matrix is e^lambda times torchlie's "
                                          "[R, t; 0, e^-lambda] (same tangent (u, omega, lambda)); compared after "
                                          "normalising the bottom-right entry to 1." if name == "Sim3" else "")
            elif op == "log":
                def build(inp, rg):
                    o = pp_native(inp["X"], rg)
                    return (lambda: o.Log().tensor()), {"_native": o}
                res["PyPose"] = Impl(build)
            elif op == "compose":
                def build(inp, rg):
                    a, b = pp_native(inp["X"], rg), pp_native(inp["Y"], rg)
                    return (lambda: (a @ b).tensor()), {"_X": a, "_Y": b}
                res["PyPose"] = Impl(build, to_common=lambda out: pp.SE3(out).matrix())
            else:
                def build(inp, rg):
                    a = pp_native(inp["X"], rg)
                    p = _leaf(inp["p"], rg)
                    return (lambda: a.Act(p)), {"_X": a, "p": p}
                res["PyPose"] = Impl(build)

    # ---------------- Theseus torchlie
    if name in ("SO3", "SE3") and op in ("exp", "log") or (name == "SE3" and op in ("compose", "act", "act_jacobian")):
        if theseus is None:
            res["Theseus"] = PEER_ERR.get("Theseus", "theseus missing")
        else:
            F = getattr(theseus.functional, name)
            pad = _pad34 if name == "SE3" else (lambda M: M)

            def th_native(X, rg, tag):
                M = _leaf(X[..., :3, :].contiguous() if name == "SE3" else X, rg)
                return M, {"_" + tag: M}

            if op == "exp":
                def build(inp, rg):
                    v = _leaf(inp["v"], rg)
                    return (lambda: F.exp(v)), {"v": v}
                res["Theseus"] = Impl(build, to_common=pad)
            elif op == "log":
                def build(inp, rg):
                    M, leaves = th_native(inp["X"], rg, "X")
                    return (lambda: F.log(M)), leaves
                res["Theseus"] = Impl(build)
            elif op == "compose":
                def build(inp, rg):
                    A, la = th_native(inp["X"], rg, "X")
                    Bm, lb = th_native(inp["Y"], rg, "Y")
                    return (lambda: F.compose(A, Bm)), {**la, **lb}
                res["Theseus"] = Impl(build, to_common=pad)
            elif op == "act":
                def build(inp, rg):
                    A, la = th_native(inp["X"], rg, "X")
                    p = _leaf(inp["p"], rg)
                    return (lambda: F.transform(A, p)), {**la, "p": p}
                res["Theseus"] = Impl(build)
            else:
                def build(inp, rg):
                    A, la = th_native(inp["X"], rg, "X")
                    p = _leaf(inp["p"], rg)
                    return (lambda: F.jtransform(A, p)[0][0]), {**la, "p": p}
                # Theseus returns the right-perturbation Jacobian d/dd (X exp(d)) p = J_left Adj_X
                res["Theseus"] = Impl(build, note="Theseus act_jacobian: `jtransform` returns the right-perturbation "
                                           "Jacobian d(X exp(d) p)/dd = (torchlie's left one) @ Adj_X; compared "
                                           "that way. It also returns d/dp and the point (same call).")
    return res


# ----------------------------------------------------------------------------------------------
# timing helpers
# ----------------------------------------------------------------------------------------------
@dataclass
class Cfg:
    sizes: List[int]
    dtypes: List[torch.dtype]
    specs: List[Spec]
    min_time: float = 0.2       # seconds of samples per measurement
    min_reps: int = 5
    max_reps: int = 100
    sample_s: float = 1e-3      # one sample lasts at least this long (tiny calls are looped)
    max_call_s: float = 2.0     # skip a peer at a size where its extrapolated call exceeds this
    loop_max: int = 64          # python-loop peers measured up to this batch size
    mem_limit: float = 8e9      # skip a peer at a size where its extrapolated peak exceeds this
    quick: bool = False
    target_B: int = 0           # the batch size the target is checked at (target_batch(sizes))


def flat_tensors(out) -> List[torch.Tensor]:
    if isinstance(out, torch.Tensor):
        return [out.tensor() if hasattr(out, "ltype") else out]
    if isinstance(out, (tuple, list)):
        return [t for o in out for t in flat_tensors(o)]
    raise TypeError(f"unexpected output type {type(out)}")


_W_CACHE: Dict = {}


def weights_like(t: torch.Tensor):
    key = (tuple(t.shape), t.dtype)
    if key not in _W_CACHE:
        gen = torch.Generator().manual_seed(1234 + sum(t.shape) * 7 + len(t.shape))
        _W_CACHE[key] = torch.randn(t.shape, generator=gen, dtype=torch.float64).to(t.dtype)
    return _W_CACHE[key]


def make_callable(impl: Impl, inp, mode: str):
    """Returns a zero-arg callable running one forward (mode 'fwd') or forward+backward."""
    run, leaves = impl.build(inp, mode == "fwd+bwd")
    if mode == "fwd":
        def f():
            with torch.no_grad():
                return run()
        return f
    if not impl.grad:
        raise NotImplementedError("no autograd")
    lv = [t for t in leaves.values() if getattr(t, "requires_grad", False)]
    out = flat_tensors(run())
    ws = [weights_like(o) for o in out]
    del out

    def f():
        # the gradient of sum(out * W) w.r.t. the inputs, as the vector-Jacobian product with
        # cotangent W: the same numbers as differentiating that scalar, without timing the two
        # output-sized temporaries (out * W, and its backward W * 1) every library would pay
        outs = flat_tensors(run())
        return torch.autograd.grad(outs, lv, grad_outputs=ws, allow_unused=True)
    return f


def time_fn(fn, cfg: Cfg) -> float:
    """Median seconds per call."""
    t0 = time.perf_counter()
    fn()                                        # warm-up (allocator, caches, lazy init)
    t_warm = time.perf_counter() - t0
    t0 = time.perf_counter()
    fn()
    t1 = time.perf_counter() - t0
    if t_warm > 1.0 and t1 > 1.0:
        # a multi-second call (huge batches): warm-up effects are noise here; median of 3 calls
        t0 = time.perf_counter()
        fn()
        return statistics.median([t_warm, t1, time.perf_counter() - t0])
    if cfg.quick and t1 > 0.05:
        return t1                   # --quick: a slow call (a peer at the target batch) is timed once
    number = max(1, int(cfg.sample_s / max(t1, 1e-8)))
    reps = int(min(cfg.max_reps, max(cfg.min_reps, cfg.min_time / max(t1 * number, 1e-9))))
    samples = []
    if number == 1 and reps == cfg.min_reps:
        samples.append(t1)          # a slow call: the probe (2nd call) is a sample too
        reps = (3 if t1 > 0.25 else reps) - 1   # very slow (huge batches): median of 3
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for _ in range(reps):
            t0 = time.perf_counter()
            for _ in range(number):
                fn()
            samples.append((time.perf_counter() - t0) / number)
    finally:
        if gc_was:
            gc.enable()
    return statistics.median(samples)


def peak_alloc_bytes(fn) -> int:
    """Peak bytes allocated by the CPU allocator during fn(), via torch.profiler(profile_memory)."""
    from torch.profiler import ProfilerActivity, profile
    fn()
    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        res = fn()
        del res
    allocs = []

    def walk(node):
        ef = node.extra_fields
        if type(ef).__name__ == "_ExtraFields_Allocation":
            allocs.append((node.start_time_ns, ef.alloc_size, ef.total_allocated))
        for c in node.children:
            walk(c)
    for root in prof.profiler.kineto_results.experimental_event_tree():
        walk(root)
    if not allocs:
        return 0
    # running sum of the allocation events' sizes (frees are negative), not their
    # total_allocated field: that is each allocator's own total (c10's CPU allocator and
    # torchlie's output cache count separately)
    allocs.sort(key=lambda a: a[0])
    live = peak = 0
    for _, size, _ in allocs:
        live += size
        peak = max(peak, live)
    return int(peak)


@contextlib.contextmanager
def quiet_stdio():
    """Silence the profiler's C++ log lines written straight to fd 1/2."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    try:
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


def fmt_t(s: Optional[float]) -> str:
    if s is None:
        return ""
    if s < 1e-3:
        return f"{s * 1e6:.3g} µs"
    if s < 1:
        return f"{s * 1e3:.3g} ms"
    return f"{s:.3g} s"


# ----------------------------------------------------------------------------------------------
# footnotes
# ----------------------------------------------------------------------------------------------
class Notes:
    def __init__(self):
        self.items: List[str] = []

    def ref(self, text: str) -> str:
        if text not in self.items:
            self.items.append(text)
        return f"[^{self.items.index(text) + 1}]"

    def render(self) -> str:
        return "\n".join(f"[^{i + 1}]: {t}" for i, t in enumerate(self.items))


# ----------------------------------------------------------------------------------------------
# numerical verification
# ----------------------------------------------------------------------------------------------
def verify(specs: List[Spec], B=8):
    rows = []
    dtype = torch.float64
    for spec in specs:
        inp = make_inputs(spec, B, dtype, seed=7)
        ref = torchlie_impl(spec)
        for col, impl in peer_impls(spec).items():
            if isinstance(impl, str):
                na = "not installed" if col in PEER_MISSING else "n/a"
                rows.append((spec.key, col, na, na, impl))
                continue
            try:
                run_r, leaves_r = ref.build(inp, True)
                run_p, leaves_p = impl.build(inp, impl.grad)
                out_p = run_p()
                c_p = (impl.to_common or (lambda o: o))(out_p)
                out_r = run_r()
                c_r = (impl.ref_map or (lambda o: o))(out_r)
                if spec.op == "act_jacobian" and col == "Theseus":
                    c_r = out_r @ spec.G.adjoint(inp["X"])
                c_p = c_p.to(c_r.dtype).reshape(c_r.shape)
                dv = (c_p - c_r).abs().max().item()
                dg, names = "—", []
                if impl.grad:
                    w = weights_like(c_r)
                    names = [k for k in leaves_p if not k.startswith("_") and k in leaves_r]
                    if names:
                        gp = torch.autograd.grad((c_p * w).sum(), [leaves_p[k] for k in names], retain_graph=True)
                        gr = torch.autograd.grad((c_r * w).sum(), [leaves_r[k] for k in names])
                        if spec.op in ("act", "act_jacobian"):
                            # torchlie's act dehomogenises (q[:3] / q[3]), so dL/dX has a bottom row; the
                            # peers' R p + t has none: compare the top 3 rows (and dL/dp)
                            gp = [a[..., :3, :] if k == "X" else a for a, k in zip(gp, names)]
                            gr = [a[..., :3, :] if k == "X" else a for a, k in zip(gr, names)]
                        dgv = max((a - b).abs().max().item() for a, b in zip(gp, gr))
                        shown = [f"d/d{k}[:3, :]" if k == "X" and spec.op.startswith("act") else f"d/d{k}" for k in names]
                        dg = f"{dgv:.1e} ({', '.join(shown)})"
                        if dgv > 1e-8 and spec.op == "exp" and col != "torch":
                            # who is right? autograd through torch.linalg.matrix_exp as the arbiter
                            tm = peer_impls(spec)["torch"]
                            run_m, leaves_m = tm.build(inp, True)
                            c_m = (impl.ref_map or (lambda o: o))(run_m())
                            gm = torch.autograd.grad((c_m * w).sum(), leaves_m["v"])[0]
                            dg += (f" MISMATCH: peer vs autograd-through-matrix_exp {(gp[0] - gm).abs().max().item():.1e}, "
                                   f"torchlie vs it {(gr[0] - gm).abs().max().item():.1e}")
                    else:
                        # native inputs only: check that the backward runs and is finite
                        f = make_callable(impl, inp, "fwd+bwd")
                        ok = all(t is None or torch.isfinite(t).all() for t in f())
                        dg = "backward runs, finite" if ok else "NON-FINITE"
                        dg += " (inputs are native, no common gradient)"
                flag = "" if dv < 1e-9 else " MISMATCH"
                rows.append((spec.key, col, f"{dv:.1e}{flag}", dg, impl.note))
            except Exception as e:
                rows.append((spec.key, col, "n/a", "n/a", "failed: " + _short(e)))
    return rows


# ----------------------------------------------------------------------------------------------
# main grid
# ----------------------------------------------------------------------------------------------
@dataclass
class Cell:
    t: Optional[float] = None      # seconds (measured or extrapolated)
    text: str = ""                 # if set, overrides (n/a, skip, —)
    extrap: bool = False


def run_grid(cfg: Cfg, notes: Notes, log=print):
    results = {}                   # (op/group, mode, dtype, B) -> {col: Cell}
    last: Dict = {}                # (key, col, dtype, mode) -> (B, t)
    mem_est: Dict = {}             # (key, col, dtype, mode) -> bytes per element
    modes = ["fwd", "fwd+bwd"]
    need_mem = max(cfg.sizes) >= (1 << 20)
    for dtype in cfg.dtypes:
        dname = str(dtype).replace("torch.", "")
        for spec in cfg.specs:
            impls = {"torchlie": torchlie_impl(spec), **peer_impls(spec)}
            for B in cfg.sizes:
                inp = make_inputs(spec, B, dtype)
                for mode in modes:
                    row = {}
                    for col, impl in impls.items():
                        lk = (spec.key, col, dname, mode)
                        if isinstance(impl, str):
                            row[col] = Cell(text=unavailable(col, impl, notes))
                            continue
                        if mode == "fwd+bwd" and not impl.grad:
                            row[col] = Cell(text="—" + notes.ref(f"{col}: no autograd (forward only)."))
                            continue
                        if impl.loop and B > cfg.loop_max:
                            if lk in last:
                                b0, t0 = last[lk]
                                row[col] = Cell(t=t0 * B / b0, extrap=True)
                            else:
                                row[col] = Cell(text="skip")
                            continue
                        if lk in last and col != "torchlie" and last[lk][0] >= 4096:
                            # (small batches are overhead-bound: extrapolate only from B >= 4096)
                            b0, t0 = last[lk]
                            est = t0 * B / b0
                            # the target rows compare with measured peers: the full run's limit there
                            limit = max(cfg.max_call_s, TARGET_CALL_S) if B == cfg.target_B else cfg.max_call_s
                            if est > limit:
                                row[col] = Cell(text="skip" + notes.ref(
                                    f"skip (slow): the call extrapolated from the previous size exceeds "
                                    f"{limit:g} s; not run."))
                                last[lk] = (B, est)
                                continue
                        try:
                            if need_mem and B >= (1 << 20):
                                if lk not in mem_est:
                                    small = make_inputs(spec, 4096, dtype)
                                    with quiet_stdio():
                                        mem_est[lk] = peak_alloc_bytes(make_callable(impl, small, mode)) / 4096
                                est_b = mem_est[lk] * B
                                if est_b > cfg.mem_limit:
                                    row[col] = Cell(text="skip" + notes.ref(
                                        f"skip (memory): peak allocation extrapolated from B=4096 exceeds "
                                        f"{cfg.mem_limit / 1e9:.1f} GB (--mem-limit-gb); not run."))
                                    continue
                            f = make_callable(impl, inp, mode)
                            t = time_fn(f, cfg)
                            del f
                            row[col] = Cell(t=t)
                            last[lk] = (B, t)
                        except Exception as e:
                            row[col] = Cell(text="n/a" + notes.ref(f"{col} ({spec.key}, {mode}): {_short(e)}"))
                        if B >= (1 << 20):
                            gc.collect()    # (~0.1 s with these modules loaded: huge batches only)
                    floor = floor_copy(spec, mode, B, dtype)
                    row["floor"] = Cell(t=time_fn(floor, cfg))
                    del floor
                    results[(spec.key, mode, dname, B)] = row
                    tl = row["torchlie"].t
                    log(f"  {spec.key:18s} {mode:8s} {dname:8s} B={B:<8d} torchlie {fmt_t(tl):>10s}  " + "  ".join(
                        f"{c} {fmt_t(r.t) if r.t else r.text.split('[')[0]}" for c, r in row.items()
                        if c != "torchlie"), flush=True)
                del inp
                _W_CACHE.clear()        # (regenerated identically from the shape-seeded generator)
    return results


def fastest_peer(row):
    """(column, seconds) of the fastest peer measured in this row (extrapolated cells are not
    measurements), or None."""
    best = None
    for c in PEERS:
        r = row.get(c)
        if r is not None and r.t is not None and not r.extrap and (best is None or r.t < best[1]):
            best = (c, r.t)
    return best


def speedup(row):
    tl = row.get("torchlie")
    if tl is None or tl.t is None:
        return ""
    best = fastest_peer(row)
    if best is None:
        return "— (peers skipped)" if any(row.get(c) is not None and row[c].text.startswith("skip")
                                          for c in PEERS) else "—"
    return f"{bench_report.fmt_ratio(best[1] / tl.t)} vs {best[0]}"


def floor_ratio(row):
    tl, fl = row.get("torchlie"), row.get("floor")
    if tl is None or tl.t is None or fl is None or not fl.t:
        return ""
    return bench_report.fmt_ratio(tl.t / fl.t)


def target_batch(sizes: List[int]) -> int:
    """The batch size the target is checked at: TARGET_B, or the largest size below it that was
    run (the smallest one if all are larger)."""
    below = [b for b in sizes if b <= TARGET_B]
    return max(below) if below else min(sizes)


def report_rows(results, B: int) -> List[bench_report.Row]:
    """The grid rows at batch size B as bench_report rows, in grid order."""
    rows = []
    for (key, mode, dname, b), row in results.items():
        if b != B:
            continue
        op, grp = key.split("/")
        best = fastest_peer(row)
        rows.append(bench_report.Row(op, grp, dname, mode, b, row["torchlie"].t, row["floor"].t,
                                     best[0] if best else None, best[1] if best else None))
    return rows


def render_grid(results, notes: Notes, target_B: Optional[int] = None):
    used = [c for c in COLUMNS if any(c in row for row in results.values())]
    head = (["op", "group", "mode", "dtype", "B"] + used
            + ["floor", "torchlie / floor", "speedup vs fastest peer", "target"])
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * 5 + ["---:"] * (len(head) - 6) + ["---"]) + "|"]
    ext_text = ("~: extrapolated linearly per element from the largest measured batch "
                "(Python-loop peers are only run for small batches); not used for the speedup.")
    for (key, mode, dname, B), row in results.items():
        op, grp = key.split("/")
        cells = []
        for c in used:
            r = row.get(c)
            if r is None:
                cells.append("—")
            elif r.text:
                cells.append(r.text)
            elif r.extrap:
                cells.append(f"~{fmt_t(r.t)}{notes.ref(ext_text)}")
            else:
                cells.append(fmt_t(r.t))
        target = ""
        if B == target_B:
            best = fastest_peer(row)
            v = bench_report.evaluate(bench_report.Row(
                op, grp, dname, mode, B, row["torchlie"].t, row["floor"].t,
                best[0] if best else None, best[1] if best else None))
            target = "met" if v.meets else "**missed**"
        lines.append("| " + " | ".join([op, grp, mode, dname, str(B)] + cells
                                       + [fmt_t(row["floor"].t), floor_ratio(row), speedup(row), target]) + " |")
    return "\n".join(lines)


def results_json(results, target_B: int):
    """Every grid row: seconds per column (None where not run; extrapolated cells flagged),
    torchlie / floor, the fastest measured peer and, at target_B, the target verdict."""
    out = []
    for (key, mode, dname, B), row in results.items():
        op, grp = key.split("/")
        best = fastest_peer(row)
        r = bench_report.Row(op, grp, dname, mode, B, row["torchlie"].t, row["floor"].t,
                             best[0] if best else None, best[1] if best else None)
        v = bench_report.evaluate(r)
        out.append({
            "op": op, "group": grp, "mode": mode, "dtype": dname, "B": B,
            "seconds": {c: cell.t for c, cell in row.items()},
            "extrapolated": sorted(c for c, cell in row.items() if cell.extrap),
            "cell_text": {c: cell.text for c, cell in row.items() if cell.text},
            "torchlie_over_floor": v.floor_ratio,
            "fastest_peer": best[0] if best else None,
            "speedup_vs_fastest_peer": v.speedup,
            "floor_limit": v.floor_limit,
            "meets_target": v.meets if B == target_B else None,
        })
    return out


def plot(results, path, dtype_name):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    keys = []
    for (key, mode, dname, B) in results:
        if key not in keys:
            keys.append(key)
    ncol = min(4, len(keys))
    nrow = math.ceil(len(keys) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.3 * nrow), squeeze=False)
    colors = {c: f"C{i}" for i, c in enumerate(COLUMNS + ["floor"])}
    colors["floor"] = "0.5"
    for ax, key in zip(axes.flat, keys):
        for mode, ls in (("fwd", "-"), ("fwd+bwd", "--")):
            for c in COLUMNS + ["floor"]:
                pts = [(B, row[c].t / B) for (k, m, d, B), row in results.items()
                       if k == key and m == mode and d == dtype_name and c in row
                       and row[c].t is not None and not row[c].extrap]
                if pts:
                    xs, ys = zip(*pts)
                    ax.plot(xs, [y * 1e9 for y in ys], ls, color=colors[c], marker=".",
                            label=f"{c} {mode}", lw=2.2 if c == "torchlie" else 1.2)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(key, fontsize=10)
        ax.set_xlabel("batch size B")
        ax.set_ylabel("ns / element")
        ax.grid(True, which="both", alpha=0.3)
    for ax in list(axes.flat)[len(keys):]:
        ax.axis("off")
    handles, labels = {}, {}
    for ax in axes.flat:
        for h, l in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(l, h)
    fig.legend(list(handles.values()), list(handles.keys()), loc="lower center",
               ncol=min(8, len(handles)), fontsize=8, bbox_to_anchor=(0.5, 0.0))
    fig.suptitle(f"time per element vs batch size ({dtype_name}; solid fwd, dashed fwd+bwd; "
                 f"gray = memory-copy floor)", fontsize=11)
    fig.tight_layout(rect=(0, 0.06 + 0.02 * (len(handles) > 8), 1, 0.97))
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------------------------
# extra sections
# ----------------------------------------------------------------------------------------------
class _CloneFn(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x):
        return x.clone()

    @staticmethod
    def backward(ctx, g):
        return g


def _sum_grad(run, lv):
    """forward, sum of the outputs, autograd.grad: the one harness for every library and the
    trivial Function (no extra graph nodes beyond one .sum() per output)."""
    outs = flat_tensors(run())
    loss = outs[0].sum()
    for o in outs[1:]:
        loss = loss + o.sum()
    return torch.autograd.grad(loss, lv)


def section_overhead(cfg: Cfg, notes: Notes):
    spec = Spec("exp", "SE3")
    inp = make_inputs(spec, 1, torch.float32)
    impls = {"torchlie": torchlie_impl(spec), **peer_impls(spec)}
    lines = ["| library | fwd per call | fwd + sum + bwd per call |", "|---|---:|---:|"]
    ocfg = Cfg(**{**cfg.__dict__, "min_time": max(cfg.min_time, 0.05), "sample_s": max(cfg.sample_s, 2e-3)})
    for col, impl in impls.items():
        if isinstance(impl, str):
            lines.append(f"| {col} | {unavailable(col, impl, notes)} | |")
            continue
        cells = []
        for mode in ("fwd", "sum"):
            try:
                if mode == "fwd":
                    cells.append(fmt_t(time_fn(make_callable(impl, inp, "fwd"), ocfg)))
                elif not impl.grad:
                    cells.append("—")
                else:
                    run, leaves = impl.build(inp, True)
                    lv = [t for t in leaves.values() if t.requires_grad]

                    cells.append(fmt_t(time_fn(lambda: _sum_grad(run, lv), ocfg)))
            except Exception as e:
                cells.append("n/a" + notes.ref(f"{col} (B=1 overhead): {_short(e)}"))
        lines.append(f"| {col} | {cells[0]} | {cells[1]} |")
    x = torch.randn(1, 6)
    xg = x.clone().requires_grad_()
    t_triv_f = time_fn(lambda: _CloneFn.apply(x), ocfg)
    t_triv_b = time_fn(lambda: _sum_grad(lambda: _CloneFn.apply(xg), [xg]), ocfg)  # the same harness
    lines.append(f"| trivial autograd.Function (clone fwd, identity bwd) on (1, 6) | {fmt_t(t_triv_f)} | {fmt_t(t_triv_b)} |")
    lines.append(f"| plain `x.clone()` of (1, 6) | {fmt_t(time_fn(lambda: x.clone(), ocfg))} | |")
    return "\n".join(lines)


def section_threads(cfg: Cfg, notes: Notes, B):
    spec = Spec("exp", "SE3")
    inp = make_inputs(spec, B, torch.float32)
    default = torch.get_num_threads()
    counts = sorted({1, 2, default})
    impls = {"torchlie": torchlie_impl(spec), **peer_impls(spec)}
    impls = {c: i for c, i in impls.items() if not isinstance(i, str) and not i.loop
             and (not cfg.quick or c in ("torchlie", "Theseus"))}
    rows = []
    for mode in ("fwd", "fwd+bwd"):
        for col in list(impls) + ["floor"]:
            times = []
            try:
                if col == "floor":
                    f = floor_copy(spec, mode, B, torch.float32)
                else:
                    f = make_callable(impls[col], inp, mode)
                torch.set_num_threads(counts[0])
                t0 = time.perf_counter()
                f()  # one call decides "too slow"; time_interleaved warms up and measures itself
                first = time.perf_counter() - t0
                if first > cfg.max_call_s:  # too slow: one call at one thread count only
                    times = [first] + [None] * (len(counts) - 1)
                else:
                    # the thread counts alternate call by call (time_interleaved), so a slow phase
                    # of this noisy VM hits every count alike instead of whichever was timing then
                    def with_threads(n):
                        def g():
                            torch.set_num_threads(n)
                            return f()
                        return g
                    med = time_interleaved({n: with_threads(n) for n in counts}, 5 if cfg.quick else 15)
                    times = [med[n] for n in counts]
            except Exception as e:
                times = [None] * len(counts)
                notes.ref(f"{col} (threads): {_short(e)}")
            finally:
                torch.set_num_threads(default)
            ratio = (f"{times[0] / times[-1]:.2f}×" if times[0] and times[-1] else "")
            rows.append(f"| {col} | {mode} | " + " | ".join(fmt_t(t) if t else "skip" for t in times) + f" | {ratio} |")
    head = (f"| library | mode | " + " | ".join(f"{n} thread{'s' if n > 1 else ''}" for n in counts)
            + f" | speedup {counts[0]}→{counts[-1]} |")
    return "\n".join([head, "|---|---|" + "---:|" * (len(counts) + 1)] + rows), counts


def section_memory(cfg: Cfg, notes: Notes, B):
    spec = Spec("exp", "SE3")
    dtype = torch.float32
    inp = make_inputs(spec, B, dtype)
    es = torch.finfo(dtype).bits // 8
    ideal = (6 + 16 + 16 + 6) * B * es   # v, X, dL/dX, dL/dv
    fresh = (16 + 16 + 6) * B * es       # what the call itself must allocate: X, dL/dX, dL/dv
    impls = {"torchlie": torchlie_impl(spec), **peer_impls(spec)}
    lines = [f"| library | peak allocated during fwd+bwd | / (inputs+outputs+grads = {ideal / 2**20:.0f} MiB) "
             f"| / (X + dL/dX + dL/dv = {fresh / 2**20:.0f} MiB, the call's unavoidable allocations) |",
             "|---|---:|---:|---:|"]
    for col, impl in impls.items():
        if isinstance(impl, str) or impl.loop:
            continue
        if cfg.quick and col not in ("torchlie", "Theseus"):
            lines.append(f"| {col} | skip (--quick) | | |")
            continue
        try:
            small = make_inputs(spec, 4096, dtype)
            with quiet_stdio():
                est = peak_alloc_bytes(make_callable(impl, small, "fwd+bwd")) / 4096 * B
            if est > cfg.mem_limit:
                lines.append(f"| {col} | skip (memory: ~{est / 2**30:.1f} GiB extrapolated from B=4096) | | |")
                continue
            f = make_callable(impl, inp, "fwd+bwd")
            with quiet_stdio():
                peak = peak_alloc_bytes(f)
            del f
            lines.append(f"| {col} | {peak / 2**20:.0f} MiB | {peak / ideal:.2f} | {peak / fresh:.2f} |")
        except Exception as e:
            lines.append(f"| {col} | n/a{notes.ref(f'{col} (memory): {_short(e)}')} | | |")
        gc.collect()
    return "\n".join(lines), ideal


def time_interleaved(fns: Dict[str, object], rounds: int, faults: Optional[Dict[str, float]] = None) -> Dict[str, float]:
    """Median seconds per call of each callable, measured round-robin (one call of each per
    round, the order rotated every round), so that a slow phase of a noisy machine hits every
    library alike instead of whichever happened to be timing then. If `faults` is given, it
    receives each callable's median minor page faults per call (getrusage)."""
    import resource
    names = list(fns)
    for f in fns.values():  # warm-up
        f()
        f()
    samples = {c: [] for c in names}
    flts = {c: [] for c in names}
    gc_was = gc.isenabled()
    gc.disable()
    try:
        for r in range(rounds):
            for c in names[r % len(names):] + names[:r % len(names)]:
                f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
                t0 = time.perf_counter()
                fns[c]()
                samples[c].append(time.perf_counter() - t0)
                flts[c].append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
    finally:
        if gc_was:
            gc.enable()
    if faults is not None:
        faults.update({c: statistics.median(v) for c, v in flts.items()})
    return {c: statistics.median(v) for c, v in samples.items()}


def section_headline(cfg: Cfg, notes: Notes, B, rounds=15):
    """The headline rows -- SE3 exp and log, fwd and fwd+bwd, float64 and float32 at B --
    for torchlie and the peers that are neither Python loops nor matrix_exp, timed interleaved
    (time_interleaved) three times: with glibc's default allocation policy; the same with
    torchlie's output cache disabled (every torchlie output then gets fresh pages, as the peers'
    outputs and temporaries do); and after mallopt(M_MMAP_THRESHOLD = M_TRIM_THRESHOLD = 1 GiB) in
    this process, which moves allocations of up to 1 GiB from fresh, zero-filled mmap pages to
    the heap (glibc's dynamic threshold otherwise depends on what the process freed before, so
    the same call can or cannot page-fault depending on history). Run last: the setting stays
    for the process. Each row also reports the median minor page faults per call."""
    import ctypes
    import ctypes.util
    cases = []
    for dtype in (torch.float64, torch.float32):
        for op in ("exp", "log"):
            spec = Spec(op, "SE3")
            impls = {"torchlie": torchlie_impl(spec), **peer_impls(spec)}
            impls = {c: i for c, i in impls.items() if not isinstance(i, str) and not i.loop and c != "torch"}
            cases.append((spec, dtype, impls, make_inputs(spec, B, dtype)))
    cols = list(dict.fromkeys(c for _, _, impls, _ in cases for c in impls)) + ["floor"]

    def measure():
        out = {}
        for spec, dtype, impls, inp in cases:
            for mode in ("fwd", "fwd+bwd"):
                fns = {c: make_callable(i, inp, mode) for c, i in impls.items()}
                # the copy floor of the grid (a copy of (read + written elements) / 2 into a resident
                # buffer), in the same round-robin: what moving the op's bytes costs with the caches
                # the others leave
                fns["floor"] = floor_copy(spec, mode, B, dtype)
                faults: Dict[str, float] = {}
                key = (spec.key, str(dtype).replace("torch.", ""), mode)
                out[key] = (time_interleaved(fns, rounds, faults), faults)
                del fns
                if B >= 65536:
                    gc.collect()    # (~0.3 s with these modules loaded: large batches only)
        return out
    before = measure()
    # the same with torchlie's output cache disabled: what its outputs cost when every call gets
    # fresh pages from glibc, as every peer's outputs and temporaries do
    cache_limit = torchlie.set_output_cache_limit(0)
    try:
        uncached = measure()
    finally:
        torchlie.set_output_cache_limit(cache_limit)
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"))
        ok = libc.mallopt(-3, 1 << 30) == 1 and libc.mallopt(-1, 1 << 30) == 1  # M_MMAP_, M_TRIM_THRESHOLD
    except (OSError, AttributeError, TypeError):
        ok = False
    after = measure() if ok else {}

    def speedup(row):
        peers = [row[c] for c in row if c not in ("torchlie", "floor")]
        return f"**{min(peers) / row['torchlie']:.1f}×**" if peers else ""

    def flt(n):
        return f"{n / 1000:.1f}k" if n >= 1000 else f"{n:.0f}"
    lines = ["| op | dtype | mode | allocation policy | " + " | ".join(cols)
             + " | speedup vs fastest peer | page faults per call (" + ", ".join(cols) + ") |",
             "|---|---|---|---|" + "---:|" * (len(cols) + 2)]
    policies = (("default", before), ("default, torchlie output cache off", uncached), ("mallopt 1 GiB", after))
    for key in before:
        for name, res in policies:
            if key not in res:
                continue
            row, faults = res[key]
            lines.append(f"| {key[0]} | {key[1]} | {key[2]} | {name} | "
                         + " | ".join(fmt_t(row[c]) if c in row else "—" for c in cols) + f" | {speedup(row)} | "
                         + ", ".join(flt(faults[c]) for c in cols if c in faults) + " |")
    if not ok:
        lines.append("")
        lines.append("(not glibc: mallopt unavailable; only the default policy was measured)")
    return "\n".join(lines)


def section_compile(cfg: Cfg, notes: Notes, sizes, dtypes):
    Gs = torchlie.SE3

    def f(v1, v2, p, w1, w2):
        X = Gs.exp(v1)
        Y = Gs.exp(v2)
        Z = Gs.compose(X, Y)
        q = Gs.act(Z, p)
        l = Gs.log(Z)
        return (q * w1).sum() + (l * w2).sum()

    lines = ["| dtype | B | eager fwd+bwd | compiled fwd+bwd | speedup | first call (compile) | "
             "max abs diff loss | max abs diff grads |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for dtype in dtypes:
        for B in sizes:
            try:
                gen = torch.Generator().manual_seed(3)
                mk = lambda *s, sc=1.0: (torch.randn(*s, generator=gen, dtype=torch.float64) * sc).to(dtype)  # noqa
                v1, v2, p = mk(B, 6, sc=0.4), mk(B, 6, sc=0.4), mk(B, 3)
                w1, w2 = mk(B, 3), mk(B, 6)
                leaves = [t.requires_grad_() for t in (v1, v2, p)]

                def step(fn):
                    loss = fn(v1, v2, p, w1, w2)
                    return (loss,) + torch.autograd.grad(loss, leaves)
                torch._dynamo.reset()
                cf = torch.compile(f, fullgraph=True, dynamic=False)
                t0 = time.perf_counter()
                out_c = step(cf)
                t_first = time.perf_counter() - t0
                out_e = step(f)
                dl = (out_c[0] - out_e[0]).abs().item()
                rel = dl / max(out_e[0].abs().item(), 1e-30)
                dg = max((a - b).abs().max().item() for a, b in zip(out_c[1:], out_e[1:]))
                te = time_fn(lambda: step(f), cfg)
                tc = time_fn(lambda: step(cf), cfg)
                lines.append(f"| {str(dtype)[6:]} | {B} | {fmt_t(te)} | {fmt_t(tc)} | {te / tc:.2f}× | "
                             f"{fmt_t(t_first)} | {dl:.1e} (rel {rel:.1e}) | {dg:.1e} |")
            except Exception as e:
                lines.append(f"| {str(dtype)[6:]} | {B} | n/a{notes.ref('torch.compile: ' + _short(e, 300))} | | | | | |")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
def mem_available():
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 16e9


def cpu_name():
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="under a minute: fewer sizes / ops / repeats")
    ap.add_argument("--out", default=None, metavar="DIR",
                    help="folder for benchmarks.md, benchmarks.png and results.json "
                         "(default: a new folder under the system's temporary directory)")
    ap.add_argument("--update-docs", action="store_true",
                    help="full run only: also write docs/benchmarks.md and docs/benchmarks.png")
    ap.add_argument("--theseus-path", default=None, metavar="DIR",
                    help="a folder searched first for the module theseus_torchlie (Theseus' torchlie, "
                         "see above); by default it is imported from sys.path / PYTHONPATH")
    ap.add_argument("--sizes", type=lambda s: [int(x) for x in s.split(",")], default=None)
    ap.add_argument("--dtypes", default=None, help="e.g. float32,float64")
    ap.add_argument("--ops", default=None, help="comma list of op/group, e.g. exp/SE3,log/SO3")
    ap.add_argument("--mem-limit-gb", type=float, default=None,
                    help="skip a peer where its extrapolated peak exceeds this (default 40%% of MemAvailable)")
    ap.add_argument("--loop-max", type=int, default=64,
                    help="largest batch the Python-loop peers (scipy, cv2) are run at; extrapolated above")
    ap.add_argument("--max-call-s", type=float, default=None,
                    help="skip a peer where its call, extrapolated from the previous size, exceeds this "
                         "(default 2 s, 0.05 s with --quick)")
    ap.add_argument("--no-extras", action="store_true", help="only the main grid")
    ap.add_argument("--headline-only", action="store_true",
                    help="only the headline section (SE3 exp/log at B=262144, interleaved, default vs "
                         "mallopt allocation policy), printed as markdown")
    ap.add_argument("--threads", type=int, default=None,
                    help="torch.set_num_threads for the whole run (default: torch's default); for "
                         "development on a busy machine only")
    args = ap.parse_args(argv)
    if args.update_docs:
        partial = [f for f, on in (("--quick", args.quick), ("--sizes", args.sizes), ("--dtypes", args.dtypes),
                                   ("--ops", args.ops), ("--no-extras", args.no_extras),
                                   ("--headline-only", args.headline_only)) if on]
        if partial:
            ap.error(f"--update-docs writes the committed docs/benchmarks.md and .png from a full run; "
                     f"it cannot be combined with {', '.join(partial)} (write such a run with --out DIR)")
    t_start = time.perf_counter()
    c_start = time.process_time()
    stamp = lambda: f"[{time.perf_counter() - t_start:5.0f} s, CPU {time.process_time() - c_start:5.0f} s] "  # noqa: E731

    if args.threads:
        torch.set_num_threads(args.threads)
    load_peers(args.theseus_path)
    if args.quick:
        sizes = [1, 64, 4096, 65536]
        dtypes = [torch.float32]
        specs = ([Spec("exp", g) for g in ("SE2", "SO3", "SE3", "Sim3", "SL3")]
                 + [Spec("log", g) for g in ("SO3", "SE3", "SL3")]
                 + [Spec(o, "SE3") for o in ("compose", "act", "act_jacobian")])
        cfg = Cfg(sizes, dtypes, specs, min_time=0.01, min_reps=3, max_reps=15, sample_s=2e-4,
                  max_call_s=0.05, loop_max=64, quick=True)
    else:
        sizes = [1, 64, 4096, 262144, 4194304]
        dtypes = [torch.float32, torch.float64]
        specs = ([Spec(o, g) for o in ("exp", "log") for g in ALL_GROUP_NAMES]
                 + [Spec(o, "SE3") for o in ("compose", "act", "act_jacobian")])
        cfg = Cfg(sizes, dtypes, specs)
    if args.sizes:
        cfg.sizes = args.sizes
    if args.dtypes:
        cfg.dtypes = [getattr(torch, d) for d in args.dtypes.split(",")]
    if args.ops:
        cfg.specs = [Spec(*s.split("/")) for s in args.ops.split(",")]
    cfg.loop_max = args.loop_max
    if args.max_call_s:
        cfg.max_call_s = args.max_call_s
    cfg.mem_limit = args.mem_limit_gb * 1e9 if args.mem_limit_gb else 0.4 * mem_available()
    tB_target = cfg.target_B = target_batch(cfg.sizes)

    notes = Notes()
    print(f"torchlie benchmark ({'quick' if args.quick else 'full'}); torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads; peers unavailable: {PEER_ERR or 'none'}", flush=True)

    if args.headline_only:
        print(section_headline(cfg, notes, 262144))
        return
    print("verifying peers against torchlie (B=8, float64) ...", flush=True)
    ver = verify(cfg.specs)
    print(stamp() + "timing ...", flush=True)
    results = run_grid(cfg, notes)

    extras = {}
    if not args.no_extras:
        print(stamp() + "B=1 overhead ...", flush=True)
        extras["overhead"] = section_overhead(cfg, notes)
        tB = 65536 if args.quick else 262144
        print(stamp() + f"thread scaling (B={tB}) ...", flush=True)
        extras["threads"] = section_threads(cfg, notes, tB) + (tB,)
        mB = 1048576
        print(stamp() + f"memory (B={mB}) ...", flush=True)
        extras["memory"] = section_memory(cfg, notes, mB) + (mB,)
        print(stamp() + "torch.compile ...", flush=True)
        csz, cdt = ([4096], [torch.float32]) if args.quick else ([4096, 262144], [torch.float32, torch.float64])
        extras["compile"] = section_compile(cfg, notes, csz, cdt)
        aB = 4096 if args.quick else 262144
        print(stamp() + f"headline rows, interleaved (B={aB}) ...", flush=True)
        extras["allocator"] = section_headline(cfg, notes, aB, rounds=3 if args.quick else 15), aB

    out_dir = pathlib.Path(args.out) if args.out else pathlib.Path(tempfile.mkdtemp(prefix="torchlie-bench-"))
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / "benchmarks.md"
    png = out_dir / "benchmarks.png"
    summary, misses = bench_report.summarize(report_rows(results, tB_target))
    dname0 = str(cfg.dtypes[0]).replace("torch.", "")
    try:
        plot(results, png, dname0)
        png_ok = True
    except Exception as e:
        png_ok = False
        print("plot failed:", _short(e))
    elapsed = time.perf_counter() - t_start

    versions = [f"torch {torch.__version__}", f"numpy {np.__version__}"]
    if kornia_lg is not None:
        versions.append(f"kornia {kornia_lg.version}")
    if pp is not None:
        versions.append(f"pypose {pp.__version__}")
    if theseus is not None:
        versions.append(f"Theseus torchlie {theseus.__version__} (as theseus_torchlie)")
    if scipy_linalg is not None:
        versions.append(f"scipy {scipy_linalg.version}")
    if cv2 is not None:
        versions.append(f"cv2 {cv2.__version__}")
    for c, e in PEER_ERR.items():
        versions.append(f"{c}: {e.rstrip('.')}")

    md = [f"# torchlie CPU benchmarks{' (--quick)' if args.quick else ''}", "",
          f"Generated by `python benchmarks/bench.py {' '.join(sys.argv[1:] if argv is None else argv)}` on "
          f"{datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}, {cpu_name()}, {os.cpu_count()} logical CPUs, "
          f"torch threads = {torch.get_num_threads()} ({'set by --threads' if args.threads else 'default'}); "
          f"run took {elapsed:.0f} s.", "",
          "Versions: " + "; ".join(versions) + ".", "",
          "## Method", "",
          "* One process, the same inputs for every library (tangents ~ N(0, 0.4²) per coordinate, elements "
          "= torchlie exp of such tangents, points ~ N(0, 1)); each library gets them converted to its own "
          "storage outside the timed region (kornia: quaternion + translation, PyPose: LieTensor, Theseus: "
          "3×4 / 3×3 matrices).",
          "* Each time is the median of repeated calls after warm-up (tiny calls are looped so a sample lasts "
          f"≥ {cfg.sample_s * 1e3:g} ms); torch's default thread count.",
          "* **fwd**: the op under `torch.no_grad()` for every library. **fwd+bwd**: forward, then the gradient "
          "of sum(out * W) with fixed random weights W w.r.t. all differentiable inputs (for kornia/PyPose/"
          "Theseus their native tensors), as the vector-Jacobian product `torch.autograd.grad(out, inputs, "
          "grad_outputs=W)` — the same numbers as differentiating the scalar, without timing the two "
          "output-sized temporaries (out * W and its backward) that every library would pay alike.",
          "* exp outputs matrices for every library (kornia/PyPose: `.matrix()` of the result); log reads each "
          "library's native storage (kornia/PyPose start from a quaternion, which favours them); compose/act "
          "outputs are native.",
          "* **floor**: `copy_` of a tensor of (read + written elements)/2 of the same dtype into a buffer "
          "allocated once (no page faults), i.e. the same "
          "number of bytes moved as the op's compulsory traffic (fwd: inputs + outputs; fwd+bwd: inputs + "
          "outputs + output grads + input grads), measured in the same run.",
          "* **torchlie / floor** = torchlie time / floor time, the same row (1 = as fast as moving its bytes).",
          "* **speedup** = fastest measured peer time / torchlie time (>1: torchlie faster); extrapolated "
          "cells are not used.",
          f"* **target** (rows at B = {tB_target}): met when the speedup is ≥ {bench_report.TARGET_SPEEDUP:g}× "
          f"or torchlie / floor is ≤ {bench_report.FLOOR_LIMITS['fwd']:g}× (fwd), "
          f"{bench_report.FLOOR_LIMITS['fwd+bwd']:g}× (fwd+bwd), {bench_report.WIDE_FLOOR_LIMIT:g}× (SL3 and "
          "Aff2 log, both modes); see [Target](#target).",
          f"* Peers are skipped at a size where the call extrapolated from the previous size exceeds "
          f"{cfg.max_call_s:g} s ({max(cfg.max_call_s, TARGET_CALL_S):g} s at B = {tB_target}), or its peak "
          f"memory extrapolated from B=4096 exceeds "
          f"{cfg.mem_limit / 1e9:.1f} GB (cells say `skip`). `—`: not applicable (the peer has no such "
          "group/op), `not installed`: the peer's module is not importable, `n/a`: failed, see the footnote.", "",
          "## Numerical check (B=8, float64, once)", "",
          "Max abs difference between each peer's result (mapped to torchlie's form) and torchlie's, and of "
          "the gradients of the same weighted sum w.r.t. the inputs both consume directly.", "",
          "| op/group | peer | max abs diff (value) | max abs diff (grad) | note |", "|---|---|---:|---|---|"]
    md += [f"| {a} | {b} | {c} | {d} | {e} |" for a, b, c, d, e in ver]
    grid_md = render_grid(results, notes, tB_target)
    md += ["", "## Timings (per call)", "", grid_md, ""]
    md += ["## Target", "",
           f"Every grid row at B = {tB_target} ({', '.join(str(d).replace('torch.', '') for d in cfg.dtypes)}; "
           f"fwd and fwd+bwd; ops: {', '.join(sp.key for sp in cfg.specs)}) is checked against: "
           f"{bench_report.criterion_text()}. The fastest peer is the fastest measured (not extrapolated) "
           "cell of the row.", "", "**" + summary.split("; misses:")[0] + "**", ""]
    if misses:
        cache_B = max((b for b in cfg.sizes if 1 < b <= IN_CACHE_B), default=None)
        if cache_B:
            md += [f"**in cache**: torchlie / floor at the per-element time of B = {cache_B}, whose operands stay "
                   "in cache, less the B = 1 call's time (per-call overhead): (t(B = "
                   f"{cache_B}) − t(1)) × {tB_target} / {cache_B} / floor, the arithmetic's own share of the ratio. "
                   "Where it is at or above the floor limit, the row's arithmetic alone (its kernel's operation "
                   "count) misses the floor leg; where it is well below, the memory traffic at the large batch "
                   "makes up the rest.", ""]
        md += ["| op | group | dtype | mode | torchlie | torchlie / floor | floor limit | in cache | "
               "speedup vs fastest peer |", "|---|---|---|---|---:|---:|---:|---:|---:|"]
        for r, v in misses:
            ic = None
            if cache_B:
                small, call = (results.get((f"{r.op}/{r.group}", r.mode, r.dtype, b)) for b in (cache_B, 1))
                if small and call:
                    ic = bench_report.in_cache_ratio(small["torchlie"].t, call["torchlie"].t, cache_B, r.B, r.floor)
            md.append(f"| {r.op} | {r.group} | {r.dtype} | {r.mode} | {fmt_t(r.t)} | "
                      + (bench_report.fmt_ratio(v.floor_ratio) if v.floor_ratio is not None else "—")
                      + f" | {v.floor_limit:g}× | " + (bench_report.fmt_ratio(ic) if ic is not None else "—") + " | "
                      + (f"{bench_report.fmt_ratio(v.speedup)} vs {r.peer}" if v.speedup is not None
                         else "no measured peer") + " |")
        md.append("")
    if png_ok:
        md += [f"![time per element vs batch size]({png.name})", "",
               f"Plot: {dname0}, time per element (ns) vs batch size, log-log.", ""]
    if extras:
        tt, counts, tB = extras["threads"]
        mt, ideal, mB = extras["memory"]
        md += ["## Per-call overhead at B=1 (SE3 exp, float32)", "",
               "Forward per call, and forward + `.sum()` + `autograd.grad`, against a trivial "
               "`torch.autograd.Function` (clone forward, identity backward) doing the same, same run.", "",
               extras["overhead"], "",
               f"## Thread scaling (SE3 exp, B={tB}, float32)", "",
               f"`torch.set_num_threads(n)` for n in {counts} (default {torch.get_num_threads()}, "
               f"{os.cpu_count()} logical CPUs), the thread counts alternating call by call (15 rounds, "
               "median).", "", tt, "",
               f"## Memory (SE3 exp fwd+bwd, B={mB}, float32)", "",
               "Peak bytes allocated by the CPU allocator during one forward+backward, from "
               "`torch.profiler.profile(profile_memory=True)` allocation events (inputs and weights allocated "
               "beforehand are not counted), against the bytes of inputs + outputs + output grads + input "
               "grads (6 + 16 + 16 + 6 floats per element).", "", mt, "",
               "## torch.compile (fullgraph=True)", "",
               "`f(v1, v2, p) = sum(act(compose(exp(v1), exp(v2)), p) * w1) + sum(log(compose(...)) * w2)` with "
               "torchlie.SE3, compiled with `torch.compile(f, fullgraph=True, dynamic=False)`; timed "
               "forward + `autograd.grad` w.r.t. v1, v2, p, compared with eager.", "", extras["compile"], "",
               f"## Headline rows, interleaved (SE3 exp and log, B={extras['allocator'][1]})", "",
               "The SE3 exp and log rows of the grid again, each library's calls interleaved round-robin with the "
               "others' (15 rounds, median; the grid above times each library in one block, so a slow phase "
               "of this noisy VM can land on one of them). Each row is timed three times: with glibc's default "
               "allocation policy; the same with torchlie's output cache disabled "
               "(`torchlie.set_output_cache_limit(0)`: every torchlie output then gets fresh pages, as the "
               "peers' outputs and temporaries do); and after `mallopt(M_MMAP_THRESHOLD, 1 GiB)` and "
               "`mallopt(M_TRIM_THRESHOLD, 1 GiB)` in this process (run last; the same as the environment "
               "variables `MALLOC_MMAP_THRESHOLD_` / `MALLOC_TRIM_THRESHOLD_`). By default glibc serves large "
               "allocations with fresh mmap pages, zero-filled on first touch (≈ 0.8 µs per 4 KiB page on this "
               "VM), above a threshold that starts at 128 KiB and rises, up to 32 MiB, to the size of mmapped "
               "blocks the process has freed, so whether an output page-faults depends on the process's "
               "history (the float64 (B, 4, 4) output at B = 262144 is exactly 32 MiB, always mmapped); even "
               "after `mallopt`, `posix_memalign`'s over-request keeps a freed heap block from fitting the next "
               "request of the same size, so the heap creeps and faults too. torchlie's output cache "
               "(csrc/output_cache.h) hands a freed output's block to the next request of its size. The last "
               "column is the median of minor page faults (getrusage) per call; **floor** is the grid's copy floor "
               "(a clone of (read + written elements) / 2) timed in the same round-robin.", "",
               extras["allocator"][0], ""]
    if notes.items:
        md += ["## Notes", "", notes.render(), ""]
    text = "\n".join(md)
    out.write_text(text)
    (out_dir / "results.json").write_text(json.dumps({
        "command": ["benchmarks/bench.py"] + list(sys.argv[1:] if argv is None else argv),
        "quick": bool(args.quick), "versions": versions, "target_batch": tB_target,
        "summary": summary, "rows": results_json(results, tB_target)}, indent=1))
    written = [out, out_dir / "results.json"] + ([png] if png_ok else [])
    if args.update_docs:
        docs = ROOT / "docs"
        shutil.copyfile(out, docs / "benchmarks.md")
        written.append(docs / "benchmarks.md")
        if png_ok:
            shutil.copyfile(png, docs / "benchmarks.png")
            written.append(docs / "benchmarks.png")
    print()
    print(grid_md)
    print()
    if extras:
        print(extras["overhead"], "", extras["threads"][0], "", extras["memory"][0], "", extras["compile"], "",
              extras["allocator"][0], sep="\n")
    print()
    print(notes.render())
    print()
    print(summary)
    print(f"\nwrote {', '.join(map(str, written))} in {elapsed:.0f} s (CPU {time.process_time() - c_start:.0f} s)")


if __name__ == "__main__":
    main()
