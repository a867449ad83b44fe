"""TORCHLIE_OUTPUT_CACHE_MB is parsed strictly, and empty_output_cache() returns memory."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

DEFAULT = 1024 << 20


def _limit(value):
    env = dict(os.environ)
    env["TORCHLIE_OUTPUT_CACHE_MB"] = value
    code = "import torchlie; print(torchlie.output_cache_info()['limit_bytes'])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    return int(out.stdout.strip().splitlines()[-1]), out.stderr


@pytest.mark.parametrize("value,expected", [("0", 0), ("64", 64 << 20), ("2048", 2048 << 20)])
def test_whole_numbers_of_mib(value, expected):
    limit, err = _limit(value)
    assert limit == expected
    assert "TORCHLIE_OUTPUT_CACHE_MB" not in err


@pytest.mark.parametrize("value", ["-1", "1e3", "0x10", "17592186044416", "", "64MB", " 64", "+5"])
def test_anything_else_warns_and_keeps_the_default(value):
    limit, err = _limit(value)
    assert limit == DEFAULT
    assert "TORCHLIE_OUTPUT_CACHE_MB" in err and "default" in err


def test_empty_output_cache_gives_memory_back():
    code = (
        "import torch, torchlie, resource\n"
        "def rss():\n"
        "    return int(open('/proc/self/statm').read().split()[1]) * resource.getpagesize()\n"
        "x = [torchlie.SE3.exp(torch.zeros(1 << 20, 6, dtype=torch.float64)) for _ in range(4)]\n"
        "del x\n"
        "before = rss()\n"
        "torchlie.set_output_cache_limit(0); torchlie.empty_output_cache()\n"
        "print(before - rss())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    freed = int(out.stdout.strip().splitlines()[-1])
    assert freed >= 3 * (128 << 20)  # of the four cached 128 MiB outputs
