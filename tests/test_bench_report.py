"""The benchmark's target criterion (benchmarks/bench_report.py) on synthetic rows."""
from __future__ import annotations

import importlib.util
import os
import sys

_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, "benchmarks", "bench_report.py")
_spec = importlib.util.spec_from_file_location("torchlie_benchmarks_bench_report", _PATH)
rep = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = rep   # (dataclasses look their module up there)
_spec.loader.exec_module(rep)

US = 1e-6


def row(op="exp", group="SE3", mode="fwd", t=1.0, floor=1.0, peer="kornia", peer_t=None, dtype="float32"):
    return rep.Row(op, group, dtype, mode, 262144, None if t is None else t * US,
                   None if floor is None else floor * US, peer if peer_t else None,
                   None if peer_t is None else peer_t * US)


def test_speedup_leg():
    assert rep.evaluate(row(t=100, floor=1, peer_t=1000)).meets          # exactly 10x
    assert not rep.evaluate(row(t=100, floor=1, peer_t=999)).meets
    v = rep.evaluate(row(t=100, floor=10, peer_t=2000))
    assert v.meets and abs(v.speedup - 20) < 1e-12 and abs(v.floor_ratio - 10) < 1e-12


def test_floor_leg_per_mode():
    assert rep.evaluate(row(t=2, floor=1)).meets                          # fwd: 2x
    assert not rep.evaluate(row(t=2.01, floor=1)).meets
    assert rep.evaluate(row(mode="fwd+bwd", t=4, floor=1)).meets          # fwd+bwd: 4x
    assert not rep.evaluate(row(mode="fwd+bwd", t=4.01, floor=1)).meets


def test_wide_floor_for_sl3_and_aff2_log():
    for g in ("SL3", "Aff2"):
        for mode in ("fwd", "fwd+bwd"):
            assert rep.floor_limit("log", g, mode) == 20
            assert rep.evaluate(row("log", g, mode, t=20, floor=1)).meets
            assert not rep.evaluate(row("log", g, mode, t=21, floor=1)).meets
    assert rep.floor_limit("exp", "SL3", "fwd") == 2
    assert rep.floor_limit("log", "SE3", "fwd") == 2


def test_missing_numbers():
    # no measured peer: only the floor decides
    assert rep.evaluate(row(t=1.5, floor=1)).meets
    assert not rep.evaluate(row(t=3, floor=1)).meets
    # no floor: only the peer decides
    assert rep.evaluate(row(t=1, floor=None, peer_t=50)).meets
    assert not rep.evaluate(row(t=1, floor=None, peer_t=5)).meets
    # no torchlie time: a miss
    v = rep.evaluate(row(t=None, floor=1, peer_t=50))
    assert not v.meets and v.speedup is None and v.floor_ratio is None


def test_summary_counts_and_lists_misses():
    rows = [row(t=1, floor=1),                                            # meets (floor)
            row("log", "SO3", "fwd+bwd", t=100, floor=10, peer_t=280, peer="PyPose"),  # misses
            row("log", "SL3", t=200, floor=10, dtype="float64"),          # meets (20x)
            row("act", "SE3", t=5, floor=1, peer_t=7, peer="Theseus")]    # misses
    line, misses = rep.summarize(rows)
    assert line.startswith("target met by 2 of 4 rows (B=262144; ")
    assert [(r.op, r.group, r.mode) for r, _ in misses] == [("log", "SO3", "fwd+bwd"), ("act", "SE3", "fwd")]
    assert "log/SO3 float32 fwd+bwd: 2.8× vs PyPose, 10× floor (limit 4×)" in line
    assert "act/SE3 float32 fwd: 1.4× vs Theseus, 5× floor (limit 2×)" in line
    assert rep.summarize([])[0].startswith("target met by 0 of 0 rows")


def test_ratio_format():
    got = [rep.fmt_ratio(x) for x in (0.1123, 5.51, 27.3, 99.7, 193.4, 3100.2)]
    assert got == ["0.11×", "5.5×", "27×", "100×", "193×", "3100×"]


def test_in_cache_ratio():
    # 40 us at B = 4096 with a 4 us call: 36 us of arithmetic, x 64 = 2304 us at B = 262144
    r = rep.in_cache_ratio(40 * US, 4 * US, 4096, 262144, 1152 * US)
    assert abs(r - 2.0) < 1e-12
    assert rep.in_cache_ratio(3 * US, 4 * US, 4096, 262144, 10 * US) == 0.0   # the call's cost only
    assert rep.in_cache_ratio(None, 4 * US, 4096, 262144, 10 * US) is None
    assert rep.in_cache_ratio(40 * US, None, 4096, 262144, 10 * US) is None
    assert rep.in_cache_ratio(40 * US, 4 * US, 4096, 262144, None) is None
