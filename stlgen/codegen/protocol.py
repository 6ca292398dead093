"""The agents' message protocol (``<name>_protocol.h``): the packet each agent broadcasts once per control period
over the edges of G_C (Section 2.5), its payload layout, the receiver's copies with their payload offsets, the
layout hash of the message plan, the design hash of the certified numbers and the check of a parameter block.

The payload of agent i's packet is its outbox, field after field (state x_i, estimates x_hat^i, relayed states,
task terms), followed by one time stamp per relayed state: the clock at which agent i received it, so a receiver
knows the age of a relayed x_r (one period more than a direct one). Every inbox block carries its time stamp.
"""
from __future__ import annotations

import hashlib
import re
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from stlgen.codegen.c_text import c_comment, c_number
from stlgen.problem.network import held_periods

#: default sensor range |x_i,c| <= SENSOR_LIMIT (state units; a run-time parameter, params.x_min/x_max)
SENSOR_LIMIT = 1e4
#: default staleness: a block older than this many control periods is stale (a relayed state is two old)
STALE_PERIODS = 3.0
#: default largest dt accepted, in spec time steps (guards a clock fault; a run-time parameter, params.dt_max)
DT_MAX_STEPS = 10.0
#: the agents' statuses (code, C name after STLGEN_, meaning), in ``<name>_protocol.h``
STATUSES = (
    (0, "OK", "all outputs valid"),
    (1, "TASK_VIOLATION", "funnel error e^psi left (-1, 0): the task funnel is violated"),
    (2, "OBSERVER_VIOLATION", "an observer error |e_r^i| reached 1, even after a re-seed"),
    (3, "NOT_FINITE", "an output is NaN or infinite"),
    (4, "KERNEL_FAILED", "the CasADi kernel reported an error"),
    (5, "BAD_SENSOR", "x_own is not finite or outside [x_min, x_max] of the parameters"),
    (6, "BAD_DT", "dt is not finite, <= 0 or above dt_max: the last good dt is used (none yet: nothing moves)"),
    (7, "STALE_MESSAGE", "a block the agent uses is older than stale_periods control periods"),
    (8, "MESSAGE_CORRUPT", "receive: the check or the payload length is wrong"),
    (9, "MESSAGE_LAYOUT", "receive: the sender was built from another message plan"),
    (10, "MESSAGE_DUPLICATE", "receive: this sequence number was received already"),
    (11, "MESSAGE_OUT_OF_ORDER", "receive: an older sequence number or time stamp than the last one"),
    (12, "MESSAGE_NOT_FINITE", "receive: a payload value is NaN or infinite"),
    (13, "MESSAGE_NOT_NEIGHBOUR", "receive: the sender is not a communication neighbour"),
    (14, "MESSAGE_INCONSISTENT", "step: the new messages drive an observer error out of (-1, 1), the last "
                                 "consistent ones do not: these are used"),
    (15, "ESTIMATE_RESEEDED", "step: an estimate outside its funnel or not finite was re-seeded from the messages"),
    (16, "DESIGN_MISMATCH", "init: the parameters' design hash or check does not match"),
    (17, "NOT_STARTED", "step before _startup"),
    (18, "INBOX_BUSY", "collect: the radio interrupt kept writing the mailbox; the previous inbox kept"),
)
#: the statuses after which u is the computed input (any other gives the safe input)
COMPUTED_INPUT = ("OK", "MESSAGE_INCONSISTENT", "ESTIMATE_RESEEDED")
#: faults the deployment harness injects (``<name>_deploy_faults``), by name -> code (``<NAME>_FAULT_*``)
FAULTS = {"sensor_nan": 1, "sensor_range": 2, "dt_nan": 3, "estimate_nan": 4, "packet_drop": 5,
          "packet_duplicate": 6, "packet_out_of_order": 7, "packet_corrupt": 8, "packet_layout": 9,
          "packet_nan": 10, "packet_inconsistent": 11}
#: the valid bit of each outbox field
VALID = {"state": "STATE", "estimates": "ESTIMATES", "relayed": "RELAYED", "terms": "TERMS"}


@dataclass(frozen=True)
class Payload:
    """Offsets (in reals) of the outbox fields in one agent's packet payload, and its size."""

    estimates: int
    relayed: int
    terms: int
    stamps: int
    size: int


def payload_of(msg, n: int, n_comm: int) -> Payload:
    """The payload layout of an agent with state size ``n``, messages ``msg`` and ``n_comm`` neighbours."""
    est = n
    rel = est + msg.n_estimates
    terms = rel + msg.n_relay_out
    stamps = terms + msg.n_terms_out
    return Payload(est, rel, terms, stamps, stamps + n_comm)


def fletcher32(data: bytes) -> int:
    """Fletcher-32 over little-endian 16-bit words, as ``<name>_fletcher32`` in C."""
    c0 = c1 = 0
    for k in range(0, len(data) - 1, 2):
        c0 = (c0 + (data[k] | (data[k + 1] << 8))) % 65535
        c1 = (c1 + c0) % 65535
    return (c1 << 16) | c0


def short_hash(text: str) -> str:
    """SHA-256 of ``text``, hex."""
    return hashlib.sha256(text.encode()).hexdigest()


def layout_hash(plan: Mapping, precision: str) -> str:
    """32 bits of SHA-256 of the message plan (every agent's sizes and copies) and the real type, hex."""
    return short_hash(precision + "\n" + "\n".join(repr(plan[a]) for a in plan))[:8]


def as_real(values: Sequence[float], precision: str) -> list[float]:
    """The numbers as the C code holds them: rounded to float32 in single precision (so the literal printed from
    the rounded value parses back to the same bits, and the parameter check computed here is the one C computes)."""
    if precision == "single":
        return [float(np.float32(v)) for v in values]
    return [float(v) for v in values]


def design_hash(problem_name: str, numbers: Mapping[str, Sequence[float]]) -> str:
    """SHA-256 of the certified numbers of every agent (initial estimates, observer and task parameters, exactly
    as the generated files hold them), hex: what ties a parameter block to the design that certified it."""
    text = problem_name + "\n" + "\n".join(f"{a}: " + " ".join(c_number(v) for v in vals)
                                           for a, vals in numbers.items())
    return short_hash(text)


def params_check(reals: Sequence[float], safe_input: int, design: str, precision: str) -> str:
    """The check of a parameter block (Fletcher-32 of its reals, safe_input and design hash), hex."""
    fmt = "<f" if precision == "single" else "<d"
    data = b"".join(struct.pack(fmt, v) for v in reals) + struct.pack("<iI", safe_input, int(design, 16))
    return f"{fletcher32(data):08x}"


def _payloads(design, plan) -> dict[str, Payload]:
    an, problem = design.analysis, design.problem
    return {a: payload_of(plan[a], problem.agent(a).n, len(an.comm_neighbours_excl(a))) for a in problem.agent_ids}


def agent_protocol(design, plan, agent: str, precision: str) -> dict:
    """The template context of one agent's protocol: its senders and their copies with payload offsets, its own
    payload, the estimate re-seed sources (eq. (observer dynamics): the relayed x_r, else the peers' estimates) and
    the default run-time parameters (their check is :func:`seal`'s)."""
    problem, an = design.problem, design.analysis
    index = problem.agent_index
    msg, pay = plan[agent], _payloads(design, plan)
    comm = {a: an.comm_neighbours_excl(a) for a in problem.agent_ids}
    field_offset = {"state": lambda p: 0, "estimates": lambda p: p.estimates, "relayed": lambda p: p.relayed,
                    "terms": lambda p: p.terms}
    senders = []
    for b in comm[agent]:
        copies = []
        for block, c in enumerate(msg.copies):
            if c.sender != b:
                continue
            stamp = pay[b].stamps + comm[b].index(c.about) if c.source_field == "relayed" else None
            copies.append({"block": block, "field": c.field, "offset": c.offset, "n": c.n,
                           "src": field_offset[c.source_field](pay[b]) + c.source_offset, "stamp_src": stamp,
                           "valid": VALID[c.source_field]})
        senders.append({"k": index[b], "display": c_comment(b), "payload": pay[b].size, "copies": copies,
                        "stamps": (pay[b].stamps, pay[b].size) if pay[b].size > pay[b].stamps else None})
    state_blocks = [next(k for k, c in enumerate(msg.copies) if c.field == "states" and c.sender == b)
                    for b in comm[agent]]
    reseed, off = [], 0
    for r in an.estimates[agent]:
        n = problem.agent(r).n
        relayed = [c.offset for c in msg.copies if c.field == "relayed_states" and c.about == r]
        peers = [c.offset for c in msg.copies if c.field == "peer_estimates" and c.about == r]
        reseed.append({"offset": off, "n": n, "relayed": relayed[0] if relayed else None, "peers": peers})
        off += n
    n = problem.agent(agent).n
    stale, slack = run_time_limits(design)
    stale = as_real([stale], precision)[0]
    net = problem.network
    dt_max = as_real([DT_MAX_STEPS * float(net.control_period if net is not None else problem.simulation.dt)],
                     precision)[0]
    limits = as_real([-SENSOR_LIMIT, SENSOR_LIMIT], precision)
    return {
        "index": index[agent], "senders": senders, "n_blocks": len(msg.copies),
        "dim_blocks": max(len(msg.copies), 1), "dim_senders": max(len(senders), 1), "payload": pay[agent].size,
        "own": pay[agent], "state_blocks": state_blocks, "reseed": reseed,
        "x_min": [limits[0]] * n, "x_max": [limits[1]] * n, "dt_max": c_number(dt_max),
        "stale_periods": c_number(stale), "stale_value": stale, "clock_slack": c_number(slack) if slack else None,
        "safe_input": "STLGEN_SAFE_HOLD", "dt_max_value": dt_max,
    }


def run_time_limits(design) -> tuple[float, float]:
    """(stale_periods, clock slack) of the agents: without a ``network:`` section, STALE_PERIODS and no slack;
    with one, the staleness admits the largest age the network allows (:func:`stlgen.problem.network.held_periods`,
    half a period of margin) and a relayed state's stamp may be ahead of the relaying packet's by the clocks'
    largest difference 2 c (the stamps are the senders' clocks)."""
    net = design.problem.network
    if net is None:
        return STALE_PERIODS, 0.0
    an = design.analysis
    links = [(b, a) for a in design.problem.agent_ids for b in an.comm_neighbours_excl(a)]
    return max(STALE_PERIODS, held_periods(net, links) + 0.5), 2.0 * net.clock_offset


def seal(proto: dict, reals: Sequence[float], design_hex: str, precision: str) -> str:
    """The check of the default parameter block: ``reals`` are xhat0, observer_p, task_p as printed, followed
    here by the sensor range, dt_max, stale_periods, safe_input (STLGEN_SAFE_HOLD = 0) and the design hash."""
    allreals = [*reals, *proto["x_min"], *proto["x_max"], proto["dt_max_value"], proto["stale_value"]]
    return params_check(allreals, 0, design_hex[:8], precision)


def protocol_context(design, plan, cname: str, aname: Mapping[str, str], design_hex: str, precision: str) -> dict:
    """The context of ``<name>_protocol.h``."""
    problem = design.problem
    pay = _payloads(design, plan)
    return {
        "statuses": STATUSES,
        "prefix": cname, "macro": cname.upper(), "layout_hash": layout_hash(plan, precision),
        "design_hash": design_hex[:8], "design_hash_full": design_hex, "n_agents": len(problem.agent_ids),
        "payload_max": max(p.size for p in pay.values()),
        "agents_display": ", ".join(c_comment(a) for a in problem.agent_ids),
        "agents": [{"c_name": aname[a], "display": c_comment(a), "k": problem.agent_index[a], "payload": pay[a].size}
                   for a in problem.agent_ids],
    }


def design_hash_of_files(files: Mapping[str, str], cname: str) -> str:
    """The design hash a generated ``<name>_protocol.h`` carries (SHA-256, hex)."""
    match = re.search(r"_DESIGN_HASH 0x[0-9a-f]+u\s+/\* of the design \(SHA-256 ([0-9a-f]{64})\)",
                      files[f"{cname}_protocol.h"])
    assert match is not None
    return match.group(1)
