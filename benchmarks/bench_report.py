"""The benchmark's target criterion and its summary, on plain numbers (no torch, no timing).

A row of the grid (op, group, dtype, mode at one batch size) meets the target when torchlie is
at least TARGET_SPEEDUP times faster than the fastest peer measured in the same run, or when its
time is within floor_limit(...) of the row's copy floor: 2x for fwd, 4x for fwd+bwd, 20x for the
SL3 and Aff2 logarithms (both modes). bench.py applies it to the rows at its target batch size;
tests/test_bench_report.py checks it on synthetic rows.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, List, Optional, Tuple

TARGET_SPEEDUP = 10.0
FLOOR_LIMITS = {"fwd": 2.0, "fwd+bwd": 4.0}
WIDE_FLOOR_LIMIT = 20.0
WIDE_FLOOR_ROWS = {("log", "SL3"), ("log", "Aff2")}


@dataclass(frozen=True)
class Row:
    """One grid row: torchlie's time, the copy floor's, and the fastest measured peer (seconds;
    None where not measured). peer is the peer's column name."""
    op: str
    group: str
    dtype: str
    mode: str          # "fwd" | "fwd+bwd"
    B: int
    t: Optional[float]
    floor: Optional[float]
    peer: Optional[str] = None
    peer_t: Optional[float] = None


@dataclass(frozen=True)
class Verdict:
    meets: bool
    floor_ratio: Optional[float]   # torchlie time / copy floor
    speedup: Optional[float]       # fastest peer time / torchlie time
    floor_limit: float


def floor_limit(op: str, group: str, mode: str) -> float:
    """The largest torchlie / floor ratio that meets the target on its own."""
    if (op, group) in WIDE_FLOOR_ROWS:
        return WIDE_FLOOR_LIMIT
    return FLOOR_LIMITS[mode]


def evaluate(row: Row) -> Verdict:
    """Whether `row` meets the target: speedup >= TARGET_SPEEDUP or torchlie / floor <= its limit.
    A row without a torchlie time misses; a missing floor or peer time only removes that leg."""
    lim = floor_limit(row.op, row.group, row.mode)
    ratio = row.t / row.floor if row.t and row.floor else None
    sp = row.peer_t / row.t if row.t and row.peer_t else None
    meets = bool(row.t) and ((sp is not None and sp >= TARGET_SPEEDUP)
                             or (ratio is not None and ratio <= lim))
    return Verdict(meets, ratio, sp, lim)


def criterion_text() -> str:
    wide = " and ".join(f"{g} {o}" for o, g in sorted(WIDE_FLOOR_ROWS, key=lambda k: k[1]))
    return (f"≥ {TARGET_SPEEDUP:g}× the fastest measured peer, or torchlie / floor ≤ "
            f"{FLOOR_LIMITS['fwd']:g}× (fwd), {FLOOR_LIMITS['fwd+bwd']:g}× (fwd+bwd), "
            f"{WIDE_FLOOR_LIMIT:g}× ({wide})")


def fmt_ratio(x: float) -> str:
    """Two significant digits, without an exponent: 0.11×, 5.5×, 27×, 193×."""
    return f"{x:.0f}×" if x >= 99.5 else f"{x:.2g}×"


def describe_miss(row: Row, v: Verdict) -> str:
    """'exp/SO2 float32 fwd+bwd: 2.8× vs kornia, 8.9× floor (limit 4×)'."""
    if not row.t:
        return f"{row.op}/{row.group} {row.dtype} {row.mode}: no torchlie time"
    sp = f"{fmt_ratio(v.speedup)} vs {row.peer}" if v.speedup is not None else "no measured peer"
    fl = f"{fmt_ratio(v.floor_ratio)} floor" if v.floor_ratio is not None else "no floor"
    return f"{row.op}/{row.group} {row.dtype} {row.mode}: {sp}, {fl} (limit {v.floor_limit:g}×)"


def in_cache_ratio(t_cache: Optional[float], t_call: Optional[float], B_cache: int, B: int,
                   floor: Optional[float]) -> Optional[float]:
    """torchlie / floor that a row at batch B would have at the per-element time measured at a
    batch B_cache small enough for its operands to stay in cache, the per-call cost t_call (the
    B = 1 call) taken off: (t_cache - t_call) * B / B_cache / floor -- the arithmetic's own share
    of the ratio. Above the row's floor limit, its arithmetic alone misses the floor leg, however
    the memory traffic is arranged. None where a number is missing."""
    if not (t_cache and floor and B_cache) or t_call is None:
        return None
    return max(t_cache - t_call, 0.0) * B / B_cache / floor


def summarize(rows: Iterable[Row]) -> Tuple[str, List[Tuple[Row, Verdict]]]:
    """(summary line, the rows that miss with their verdicts), in the rows' order."""
    rows = list(rows)
    verdicts = [(r, evaluate(r)) for r in rows]
    misses = [(r, v) for r, v in verdicts if not v.meets]
    sizes = sorted({r.B for r in rows})
    at = "B=" + ",".join(map(str, sizes)) if sizes else "no rows"
    line = (f"target met by {len(rows) - len(misses)} of {len(rows)} rows ({at}; {criterion_text()})")
    if misses:
        line += "; misses: " + "; ".join(describe_miss(r, v) for r, v in misses)
    return line, misses
