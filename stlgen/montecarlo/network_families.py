"""Worst-case network families (``stlgen montecarlo SPEC --worst-case`` when the spec has a ``network:`` section),
crossed with the disturbance families of :mod:`stlgen.montecarlo.adversarial`: each member is the spec's network
with the worst the bound allows in one respect (docs/network.md, "Worst-case networks").

- ``network_max_delay``: every message at its link's largest delay, none lost, clocks aligned;
- ``network_bursts``: every message at the largest delay and, on every link, the longest burst lost, then one
  delivered (the largest information age the bound allows, all the time), clocks offset by +c and -c alternately;
- ``network_random``: the spec's own distribution: delays uniform in [0, d] (messages overtake each other) and
  Bernoulli losses capped at the burst, clocks drawn in [-c, c], from the network's seed.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

from stlgen.problem.network import Network

NETWORK_FAMILIES = ("network_max_delay", "network_bursts", "network_random")


@dataclass(frozen=True)
class NetworkMember:
    family: str
    name: str
    network: Network
    loss_pattern: str
    clock_offsets: tuple[float, ...] | None


def network_members(network: Network, n_agents: int, families=NETWORK_FAMILIES) -> list[NetworkMember]:
    """The members of ``families`` for ``network`` (agents in spec order for the clock offsets)."""
    c = network.clock_offset
    out = []
    if "network_max_delay" in families:
        quiet = replace(network, delay_distribution="max", loss=0.0, burst=0,
                        links=tuple(replace(k, loss=0.0, burst=0) for k in network.links))
        out.append(NetworkMember("network_max_delay", "max delay", quiet, "bernoulli", (0.0,) * n_agents))
    if "network_bursts" in families:
        worst = replace(network, delay_distribution="max")
        offsets = tuple(c if k % 2 == 0 else -c for k in range(n_agents))
        out.append(NetworkMember("network_bursts", "max delay + bursts", worst, "bursts", offsets))
    if "network_random" in families:
        out.append(NetworkMember("network_random", f"random (seed {network.seed})", network, "bernoulli", None))
    return out
