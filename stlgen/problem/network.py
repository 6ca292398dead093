"""The network the agents exchange their messages over (the spec's ``network:`` section).

The paper's closed loop (eq. (agent's dynamic), eq. (observer dynamics), eq. (agent's input)) is continuous in
time: every agent reads its neighbours' states, estimates and task terms at the instant they are produced. A
deployment reads them from messages, sent once per ``exchange_period`` T, each delivered at most ``delay`` d after
it was sent or lost (at most ``burst`` B lost in a row on a link); each agent steps its own law once per
``control_period`` h on its own measured state and holds u in between. What an agent uses from another agent is
then at most

    tau = T + d + B T        (the information age bound; docs/network.md, "The information age")

old when it is read, and up to h more while u is held. Without a ``network:`` section a problem has no network
(``Problem.network is None``): the design certifies the paper's continuous-time loop, as it always did.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from stlgen.errors import SpecError

#: what the receiver does with a remote quantity between two messages
PREDICTIONS = ("hold", "model")
#: how the simulation draws each message's delay: every message at the bound, or uniformly in [0, bound]
DELAY_DISTRIBUTIONS = ("max", "uniform")


def _finite(value: float, what: str, *, positive: bool) -> float:
    """A finite number, > 0 (``positive``) or >= 0; NaN and infinities are refused by name."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(f"network: {what} must be a number, got {value!r}")
    v = float(value)
    if math.isnan(v):
        raise SpecError(f"network: {what} is NaN")
    if math.isinf(v):
        raise SpecError(f"network: {what} is infinite: the information age would be unbounded")
    if positive and not v > 0:
        raise SpecError(f"network: {what} must be > 0, got {v:g}")
    if not positive and v < 0:
        raise SpecError(f"network: {what} must be >= 0, got {v:g}")
    return v


def _loss(probability: float, burst: int | None, what: str) -> tuple[float, int]:
    """Bernoulli loss probability in [0, 1) and the longest run of lost messages (required when p > 0)."""
    p = _finite(probability, f"{what}loss probability", positive=False)
    if not p < 1:
        raise SpecError(f"network: {what}loss probability {p:g} must be < 1: with p >= 1 no message arrives and "
                        "the information age is unbounded")
    if burst is None:
        if p > 0:
            raise SpecError(f"network: {what}loss probability {p:g} > 0 needs a longest burst (loss: burst): "
                            "without one, Bernoulli losses make the information age unbounded")
        return p, 0
    if isinstance(burst, bool) or not isinstance(burst, int) and not (isinstance(burst, float) and burst.is_integer()):
        raise SpecError(f"network: {what}loss burst must be a whole number of messages, got {burst!r}")
    b = int(burst)
    if b < 0:
        raise SpecError(f"network: {what}loss burst must be >= 0, got {b}")
    return p, b


@dataclass(frozen=True)
class Link:
    """Overrides of one communication edge ``(a, b)`` (both directions): its own largest delay and losses; a
    field left ``None`` takes the network's value (filled in by :class:`Network`)."""

    edge: tuple[str, str]
    delay: float | None = None
    loss: float | None = None
    burst: int | None = None

    def __post_init__(self) -> None:
        a, b = (str(v) for v in self.edge)
        if a == b:
            raise SpecError(f"network: link {a}-{b} joins an agent to itself")
        object.__setattr__(self, "edge", tuple(sorted((a, b))))
        name = f"link {a}-{b}: "
        if self.delay is not None:
            object.__setattr__(self, "delay", _finite(self.delay, name + "delay", positive=False))
        if self.loss is not None:
            p, burst = _loss(self.loss, self.burst, name)
            object.__setattr__(self, "loss", p)
            object.__setattr__(self, "burst", burst)
        elif self.burst is not None:
            _loss(0.0, self.burst, name)

    def resolved(self, delay: float, loss: float, burst: int) -> "Link":
        """This override with its unset fields taken from the network."""
        return Link(self.edge, delay if self.delay is None else self.delay, loss if self.loss is None else self.loss,
                    burst if self.burst is None else self.burst)

    def age(self, exchange_period: float) -> float:
        """tau of this link: T + d + B T (docs/network.md, "The information age")."""
        return exchange_period * (1 + int(self.burst or 0)) + float(self.delay or 0.0)


@dataclass(frozen=True)
class Network:
    """A frozen description of the exchange: ``Network(exchange_period=0.01, delay=0.01, loss=0.1, burst=3)``.

    - ``exchange_period`` T (s): every agent broadcasts its outbox once per T;
    - ``control_period`` h (s, default T): every agent steps its law on its own measured state once per h; T must
      be a whole multiple of h;
    - ``delay`` d (s): the largest delay of a message; ``delay_distribution``: ``max`` (every message at d) or
      ``uniform`` (drawn in [0, d], so messages overtake each other) for simulation;
    - ``loss`` (Bernoulli probability in [0, 1)) and ``burst`` (the longest run of lost messages of one link);
    - ``clock_offset`` (s): the largest offset of an agent's clock from true time (simulation draws one per agent
      in [-clock_offset, clock_offset]);
    - ``prediction``: ``hold`` (zero-order hold of the last message) or ``model`` (the receiver integrates the
      sender's last state with the sender's dynamics and the input the message carries);
    - ``links``: per-edge overrides (:class:`Link`), at most one per edge of G_C;
    - ``seed``: the seed of the simulated network's draws (delays, losses, clock offsets).
    """

    exchange_period: float
    control_period: float | None = None
    delay: float = 0.0
    delay_distribution: str = "max"
    loss: float = 0.0
    burst: int | None = None
    clock_offset: float = 0.0
    prediction: str = "hold"
    links: tuple[Link, ...] = ()
    seed: int = 0

    def __post_init__(self) -> None:
        period = _finite(self.exchange_period, "exchange_period", positive=True)
        object.__setattr__(self, "exchange_period", period)
        control = period if self.control_period is None else _finite(self.control_period, "control_period",
                                                                      positive=True)
        object.__setattr__(self, "control_period", control)
        steps = period / control
        if control > period * (1 + 1e-12) or abs(steps - round(steps)) > 1e-9 * steps:
            raise SpecError(f"network: exchange_period {period:g} s must be a whole multiple of control_period "
                            f"{control:g} s (the agents send once every so many control periods)")
        object.__setattr__(self, "delay", _finite(self.delay, "delay", positive=False))
        p, b = _loss(self.loss, self.burst, "")
        object.__setattr__(self, "loss", p)
        object.__setattr__(self, "burst", b)
        object.__setattr__(self, "clock_offset", _finite(self.clock_offset, "clock_offset", positive=False))
        if self.delay_distribution not in DELAY_DISTRIBUTIONS:
            raise SpecError(f"network: delay_distribution {self.delay_distribution!r} is not one of "
                            f"{', '.join(DELAY_DISTRIBUTIONS)}")
        if self.prediction not in PREDICTIONS:
            raise SpecError(f"network: prediction {self.prediction!r} is not one of {', '.join(PREDICTIONS)}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < 2**63:
            raise SpecError(f"network: seed {self.seed!r} must be an integer in [0, 2^63)")
        seen: set[tuple[str, str]] = set()
        for link in self.links:
            if not isinstance(link, Link):
                raise SpecError(f"network: every link override must be a Link, got {link!r}")
            if link.edge in seen:
                raise SpecError(f"network: link {link.edge[0]}-{link.edge[1]} is overridden twice")
            seen.add(link.edge)
        object.__setattr__(self, "links", tuple(sorted((k.resolved(self.delay, p, b) for k in self.links),
                                                       key=lambda k: k.edge)))

    @property
    def steps_per_exchange(self) -> int:
        """How many control periods one exchange period holds."""
        return int(round(self.exchange_period / float(self.control_period or self.exchange_period)))

    def link(self, a: str, b: str) -> Link:
        """The delay and losses of the edge a-b (its override, else the network's own)."""
        edge = tuple(sorted((str(a), str(b))))
        for link in self.links:
            if link.edge == edge:
                return link
        return Link(edge=(str(a), str(b)), delay=self.delay, loss=self.loss, burst=self.burst)

    def age(self, a: str, b: str, exchange_period: float | None = None) -> float:
        """tau of the edge a-b at this (or another) exchange period: T + d + B T."""
        return self.link(a, b).age(self.exchange_period if exchange_period is None else exchange_period)

    def with_period(self, exchange_period: float) -> "Network":
        """The same network at another exchange period (control period kept when it still divides it, else equal)."""
        h = float(self.control_period or exchange_period)
        q = exchange_period / h
        control = h if q >= 1 and abs(q - round(q)) <= 1e-9 * q else exchange_period
        return Network(exchange_period=exchange_period, control_period=control, delay=self.delay,
                       delay_distribution=self.delay_distribution, loss=self.loss, burst=self.burst,
                       clock_offset=self.clock_offset, prediction=self.prediction, links=self.links, seed=self.seed)

    def as_dict(self) -> dict:
        return {
            "exchange_period": self.exchange_period, "control_period": self.control_period, "delay": self.delay,
            "delay_distribution": self.delay_distribution, "loss": self.loss, "burst": self.burst,
            "clock_offset": self.clock_offset, "prediction": self.prediction, "seed": self.seed,
            "links": [{"link": list(k.edge), "delay": k.delay, "loss": k.loss, "burst": k.burst}
                      for k in self.links],
        }

    def describe(self) -> str:
        """One line for the CLI: ``network: T = 10 ms, h = 1 ms, delay <= 10 ms (uniform), loss 10 % ...``."""
        ms = 1e3
        text = (f"network: exchange every {self.exchange_period * ms:g} ms, control every "
                f"{float(self.control_period or 0) * ms:g} ms, delay <= {self.delay * ms:g} ms "
                f"({self.delay_distribution}), loss {self.loss * 100:g} % (bursts <= {self.burst}), "
                f"clock offsets <= {self.clock_offset * ms:g} ms, prediction {self.prediction}, seed {self.seed}")
        if self.links:
            text += f", {len(self.links)} link override(s)"
        return text


def held_periods(network: Network, links: Sequence[tuple[str, str]]) -> float:
    """The largest age, in control periods h, that a block an agent holds can reach on ``network`` (the largest
    age a receiver's staleness check must admit; docs/network.md, "The network in simulation"): a message sent at
    an exchange is read from the first control period at or after its arrival (at least one later), at most B of
    a link's messages in a row are lost, so a direct block is at most a = E (1 + B) + max(1, ceil(d / h)) - 1
    periods old (E = T / h); a relayed state is two hops, 2 a; the clocks' offsets add up to 2 c / h."""
    h = float(network.control_period or network.exchange_period)
    every = network.steps_per_exchange
    worst = 0
    for a, b in links:
        link = network.link(a, b)
        hops = max(1, math.ceil(float(link.delay or 0.0) / h * (1 - 1e-12)))
        worst = max(worst, every * (1 + int(link.burst or 0)) + hops - 1)
    return 2.0 * worst + 2.0 * network.clock_offset / h


def check_links(network: Network, communication: tuple[tuple[str, str], ...]) -> None:
    """Every per-link override names an edge of G_C (Assumption 2's graph)."""
    edges = {tuple(sorted(e)) for e in communication}
    for link in network.links:
        if link.edge not in edges:
            raise SpecError(f"network: link {link.edge[0]}-{link.edge[1]} is not an edge of the communication graph")
