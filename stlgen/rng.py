"""SplitMix64 (Steele, Lea & Flood 2014), the counter-based generator drawn identically in C
(``templates/disturbance.c.j2``) and in Python: the disturbance's draws, the Monte Carlo seeds and the remark
check's sample points. A leaf: it imports nothing of stlgen."""
from __future__ import annotations

import numpy as np

MASK = (1 << 64) - 1


def splitmix64(x: int) -> int:
    x = (x + 0x9E3779B97F4A7C15) & MASK
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & MASK
    return x ^ (x >> 31)


def _splitmix64_array(x: np.ndarray) -> np.ndarray:
    """splitmix64 on a uint64 array (numpy's uint64 arithmetic wraps modulo 2^64, as C's does)."""
    with np.errstate(over="ignore"):
        x = x + np.uint64(0x9E3779B97F4A7C15)
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return x ^ (x >> np.uint64(31))


def uniform_draw(seed: int, index: int, n: int, bound: float) -> np.ndarray:
    """Component k of hold interval ``index``: bound (2 u - 1), u = top 53 bits of
    splitmix64(splitmix64(splitmix64(seed) ^ index) ^ k) / 2^53."""
    base = np.uint64(splitmix64(splitmix64(seed) ^ (index & MASK)))
    r = _splitmix64_array(base ^ np.arange(n, dtype=np.uint64))
    return bound * (2.0 * ((r >> np.uint64(11)).astype(np.float64) * 2.0**-53) - 1.0)


SEED_BITS = 63  # the Disturbance model accepts seeds in [0, 2^63)


def run_seed(base_seed: int, k: int) -> int:
    """The disturbance seed of run ``k``: splitmix64(splitmix64(base_seed) ^ k), reduced to [0, 2^63)."""
    return splitmix64(splitmix64(int(base_seed) & MASK) ^ (int(k) & MASK)) >> (64 - SEED_BITS)
