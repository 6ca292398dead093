"""The spec's ``network:`` section (docs/spec-format.md, "network"), read into a
:class:`~stlgen.problem.network.Network`.

```yaml
network:
  exchange_period: 0.01        # T (s), required
  control_period: 0.001        # h (s), default T; T must be a whole multiple of h
  delay: 0.01                  # the largest delay d of a message (s), default 0
  delay_distribution: uniform  # max (every message at d, default) or uniform in [0, d] (simulation)
  loss: {probability: 0.1, burst: 3}   # Bernoulli losses, at most `burst` in a row on a link
  clock_offset: 0.0            # the largest offset of an agent's clock (s)
  prediction: hold             # hold (zero-order hold) or model (integrate the sender's dynamics)
  seed: 0                      # the simulated network's draws
  links:                       # per-edge overrides; unset fields take the values above
    - {link: [2, 3], delay: 0.02, loss: {probability: 0.2, burst: 4}}
```
"""
from __future__ import annotations

from typing import Mapping

from stlgen.errors import SpecError
from stlgen.problem.network import DELAY_DISTRIBUTIONS, PREDICTIONS, Link, Network, check_links

NETWORK_KEYS = ("exchange_period", "control_period", "delay", "delay_distribution", "loss", "clock_offset",
                "prediction", "seed", "links")
LOSS_KEYS = ("probability", "burst")
LINK_KEYS = ("link", "delay", "loss")


def read_network(values, node, agents: Mapping, communication: tuple[tuple[str, str], ...]) -> Network | None:
    """``values``: the spec reader's typed-value helper (numbers, strings, agent ids, located errors)."""
    if node is None:
        return None
    entries = values.mapping(node, "network", NETWORK_KEYS, required=("exchange_period",))
    args: dict = {}
    for key in ("exchange_period", "control_period", "delay", "clock_offset"):
        if key in entries:
            args[key] = values.number(entries[key][1], f"network: {key}")
    if "delay_distribution" in entries:
        args["delay_distribution"] = values.string(entries["delay_distribution"][1], "network: delay_distribution",
                                                   DELAY_DISTRIBUTIONS)
    if "prediction" in entries:
        args["prediction"] = values.string(entries["prediction"][1], "network: prediction", PREDICTIONS)
    if "seed" in entries:
        args["seed"] = values.number(entries["seed"][1], "network: seed", integer=True,
                                     check=(lambda v: 0 <= v < 2**63, "in [0, 2^63)"))
    if "loss" in entries:
        args["loss"], args["burst"] = _loss(values, entries["loss"][1], "network: loss")
    links = []
    if "links" in entries:
        for k, item in enumerate(values.sequence(entries["links"][1], "network: links")):
            links.append(_link(values, item, f"network: links[{k}]", agents))
    try:
        network = Network(**args, links=tuple(link for link, _node in links))
    except SpecError as err:
        raise values.locate_by_key(err, entries, node) from None
    try:
        check_links(network, communication)
    except SpecError as err:
        bad = next((n for link, n in links if f"{link.edge[0]}-{link.edge[1]}" in err.bare_message), node)
        raise values.relocate(err, bad) from None
    return network


def _loss(values, node, what: str) -> tuple[float, int | None]:
    entries = values.mapping(node, what, LOSS_KEYS, required=("probability",))
    p = values.number(entries["probability"][1], f"{what}: probability")
    burst = (values.number(entries["burst"][1], f"{what}: burst", integer=True) if "burst" in entries else None)
    return p, burst


def _link(values, item, what: str, agents: Mapping) -> tuple[Link, object]:
    entries = values.mapping(item, what, LINK_KEYS, required=("link",))
    ends = values.sequence(entries["link"][1], f"{what}: link")
    if len(ends) != 2:
        raise values.error(entries["link"][1], f"{what}: link must name two agents, got {len(ends)}")
    a, b = (values.known_agent(n, f"{what}: link", agents) for n in ends)
    kwargs: dict = {}
    if "delay" in entries:
        kwargs["delay"] = values.number(entries["delay"][1], f"{what}: delay")
    if "loss" in entries:
        kwargs["loss"], kwargs["burst"] = _loss(values, entries["loss"][1], f"{what}: loss")
    try:
        return Link((a, b), **kwargs), item
    except SpecError as err:
        raise values.relocate(err, item) from None
