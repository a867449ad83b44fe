"""The output cache of the CPU kernels (csrc/output_cache.h).

Large outputs (>= 128 KiB) of torchlie's CPU ops come from a bounded cache of freed blocks: a
training loop that calls the same ops on the same batch sizes every iteration gets its previous
outputs' memory back, already faulted in, instead of fresh zero-filled pages from the OS (which
cost more than the kernels themselves at large batches: ~6.5 ms of page faults for a 1.5 ms
float64 SE3 exp at B = 262144 on the CI machine). At most ``limit`` bytes of free blocks are
kept (default 1 GiB, or ``TORCHLIE_OUTPUT_CACHE_MB`` at import), least recently freed evicted
first; live outputs are ordinary CPU tensors.
"""
from typing import Dict

from . import _C


def output_cache_info() -> Dict[str, int]:
    """The cache's state: ``limit_bytes``, ``cached_bytes`` / ``cached_blocks`` (free blocks held),
    ``live_bytes`` (held by live tensors), ``hits`` and ``misses`` (requests served from the cache /
    by a new allocation, since import)."""
    return _C.output_cache_info()


def set_output_cache_limit(limit_bytes: int) -> int:
    """Keep at most ``limit_bytes`` of free blocks (0 disables caching: every block is freed when
    its tensor is); evicts down to the new limit at once. Returns the previous limit."""
    if isinstance(limit_bytes, bool) or not isinstance(limit_bytes, int):
        raise TypeError(f"set_output_cache_limit: expected an int number of bytes, got {type(limit_bytes).__name__}")
    if limit_bytes < 0:
        raise ValueError(f"set_output_cache_limit: the limit must be >= 0 bytes, got {limit_bytes}")
    return _C.set_output_cache_limit(limit_bytes)


def empty_output_cache() -> None:
    """Free every cached free block now (live outputs are unaffected)."""
    _C.empty_output_cache()
