"""Check mode per thread, with tolerances of the input's dtype, on every path."""
from __future__ import annotations

import threading

import pytest
import torch

import torchlie

from conftest import GROUP_NAMES, exp_ref, random_points, random_tangents


def _invalid(name):
    X = exp_ref(name, random_tangents(name, 3, scale=0.5, seed=1))
    X[1] = 0
    return X


def test_a_block_applies_to_its_own_thread_only():
    G = torchlie.SE3
    X = _invalid("SE3")
    inside, release, done = threading.Event(), threading.Event(), threading.Event()
    errors = []

    def worker():
        with torchlie.checking():
            inside.set()
            try:
                G.log(X)
                errors.append("no error inside the worker's block")
            except ValueError:
                pass
            release.wait(10)
        done.set()

    t = threading.Thread(target=worker)
    t.start()
    assert inside.wait(10)
    G.log(X)  # this thread has no block: off
    with torchlie.checking():  # overlapping blocks of two threads
        with pytest.raises(ValueError):
            G.log(X)
        release.set()
        assert done.wait(10)
    t.join(10)
    assert not errors
    G.log(X)  # both blocks left: off everywhere
    assert not torchlie._checking.enabled


def test_set_checking_is_the_default_of_every_thread():
    G = torchlie.SE3
    X = _invalid("SE3")
    seen = []
    torchlie.set_checking(True)
    try:
        def worker():
            try:
                G.log(X)
                seen.append("accepted")
            except ValueError:
                seen.append("raised")

        t = threading.Thread(target=worker)
        t.start()
        t.join(10)
        with torchlie.checking(False):
            G.log(X)  # this thread's block takes precedence
    finally:
        torchlie.set_checking(False)
    assert seen == ["raised"]
    G.log(X)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16, torch.float32])
@pytest.mark.parametrize("name", GROUP_NAMES)
def test_valid_elements_pass_in_their_own_precision(name, dtype):
    G = getattr(torchlie, name)
    X = exp_ref(name, random_tangents(name, 16, scale=0.5, seed=2)).to(dtype)
    with torchlie.checking():
        G.inv(X)
        with pytest.raises(ValueError, match="batch index"):
            G.inv(_invalid(name).to(dtype))


@pytest.mark.parametrize("name", GROUP_NAMES)
def test_fused_normal_equations_are_checked(name):
    G = getattr(torchlie, name)
    X = _invalid(name)
    p = random_points(name, 3, 5)
    w = torch.ones(3, 5, dtype=torch.float64)
    with torch.no_grad():
        G.act_normal_equations(X, p, p, w)  # off: the fused pass runs
        with torchlie.checking():
            with pytest.raises(ValueError, match=r"batch index \(1,\)"):
                G.act_normal_equations(X, p, p, w)
