"""The simulated network of a deployment run (``<name>_deploy.c``): the C struct of the network's numbers, per
directed link in the harness's order, with the clock offsets drawn from the network's seed (docs/network.md,
"The network in simulation").

The loss patterns: ``bernoulli`` (each message lost with the link's probability, never more than its burst in a
row) and ``bursts`` (the worst case of the bound: a burst lost, then one delivered, on every link). The delay:
the network's ``delay_distribution`` (``max``: every message at its link's bound; ``uniform`` in [0, bound], so
messages overtake each other and the receiver discards the older by sequence number).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stlgen.errors import SimulationError
from stlgen.problem.network import Network, held_periods
from stlgen.rng import splitmix64

LOSS_PATTERNS = ("bernoulli", "bursts")
MASK = (1 << 64) - 1


def uniform_unit(seed: int, stream: int, purpose: int) -> float:
    """A uniform draw in [0, 1) from (seed, stream, purpose), SplitMix64 as the disturbance's."""
    x = splitmix64(splitmix64((seed ^ 0x6E6574776F726B) & MASK) ^ ((stream << 32) & MASK) ^ ((purpose << 60) & MASK))
    return (x >> 11) * 2.0**-53


@dataclass(frozen=True)
class NetworkArrays:
    """The per-link and per-agent numbers handed to ``<name>_deploy``; kept alive over the call."""

    link_delay: np.ndarray
    link_loss: np.ndarray
    link_burst: np.ndarray
    clock_offsets: np.ndarray
    slots: int
    exchange_every: int
    delay_kind: int
    loss_kind: int
    seed: int
    stale_periods: float


def clock_offsets(network: Network, agents: tuple[str, ...], given: tuple[float, ...] | None) -> np.ndarray:
    """Each agent's clock at t = 0: ``given``, else drawn uniformly in [-c, c] from the network's seed."""
    if given is not None:
        if len(given) != len(agents) or not all(math.isfinite(v) and abs(v) <= network.clock_offset + 1e-15
                                                for v in given):
            raise SimulationError(f"clock offsets {given} must be one per agent, each within "
                                  f"+-{network.clock_offset:g} s (network: clock_offset)")
        return np.array(given, dtype=float)
    c = network.clock_offset
    return np.array([c * (2.0 * uniform_unit(network.seed, k, 3) - 1.0) for k in range(len(agents))], dtype=float)


def network_arrays(network: Network, links: list[tuple[str, str]], agents: tuple[str, ...], *,
                   loss_pattern: str = "bernoulli", offsets: tuple[float, ...] | None = None) -> NetworkArrays:
    """``links``: (sender id, receiver id) per directed link, in the harness's order."""
    if loss_pattern not in LOSS_PATTERNS:
        raise SimulationError(f"loss pattern {loss_pattern!r} is not one of {', '.join(LOSS_PATTERNS)}")
    if network.prediction != "hold":
        raise SimulationError(f"network prediction {network.prediction!r}: the agents' C holds the last message "
                              "(zero-order hold); model-based prediction is not generated into them yet")
    props = [network.link(a, b) for a, b in links]
    delay = np.array([k.delay for k in props], dtype=float)
    in_flight = max((d for d in delay), default=0.0) / network.exchange_period
    return NetworkArrays(
        link_delay=delay, link_loss=np.array([k.loss for k in props], dtype=float),
        link_burst=np.array([int(k.burst or 0) for k in props], dtype=np.int64),
        clock_offsets=clock_offsets(network, agents, offsets), slots=int(math.floor(in_flight)) + 2,
        exchange_every=network.steps_per_exchange, delay_kind=1 if network.delay_distribution == "uniform" else 0,
        loss_kind=LOSS_PATTERNS.index(loss_pattern), seed=network.seed % (1 << 64),
        stale_periods=held_periods(network, links) + 0.5)
