"""What ``stlgen design`` says about the network (docs/network.md): the information ages, the senders' speed
bounds, the margins of (T) and (O) with the binding one first, the longest period they hold at, and the verdict."""
from __future__ import annotations

from typing import Callable

from stlgen.design.network.verdict import NetworkDesign


def network_lines(nd: NetworkDesign, top: int = 5) -> list[str]:
    m = nd.margins
    lines = [nd.network.describe()]
    worst_age = max(m.ages.values(), default=0.0)
    lines.append(f"network: information age tau + h <= {worst_age * 1e3:.4g} ms (largest over the links); "
                 f"sub-funnel margins mu = {m.mu:g} (tasks), mu_o = {m.mu_observer:g} (observers)")
    lines.append("network: sender speed bounds " + ", ".join(
        f"{a}: {v:.4g} (u <= {m.input_bounds[a]:.4g})" for a, v in m.speeds.items()))
    for x in sorted(m.items, key=lambda x: x.normalized)[:top]:
        lines.append(f"network: {x.describe()} (normalized margin {x.normalized:.4g})")
    bound = nd.max_period_bound
    lines.append("network: (T) and (O) hold up to T = " + (f"{bound:.4g} s" if bound > 0 else
                                                           "no period (delay, bursts and h alone exceed them)")
                 + (f"; on an ideal network (d = 0, no losses, h = T) up to {nd.ideal_period_bound:.4g} s"
                    if nd.ideal_period_bound else ""))
    lines.append(("network: certified" if nd.certified else "network: NOT certified: ") + nd.reason)
    return lines


def print_network(nd: NetworkDesign, echo: Callable[[str], None]) -> None:
    for line in network_lines(nd):
        echo(line)
