"""Faults injected into the deployment harness (``<name>_deploy_faults``) and the names of the statuses it counts:
the agents' own (``<name>_protocol.h``, :data:`stlgen.codegen.protocol.STATUSES`) after the simulation's."""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from stlgen.codegen.protocol import FAULTS, STATUSES
from stlgen.errors import SimulationError
from stlgen.sim.result import STATUS, describe_violation

#: one injected fault: (kind of FAULTS, agent id, first control period, periods)
Fault = tuple[str, str, int, int]


def deploy_status(status: int) -> str:
    """The name of a status the harness returns: the simulation's names, then the agents' own, then the harness's
    bad argument (``STLGEN_N_STATUS``)."""
    if status == len(STATUSES):
        return "bad_argument"
    if status < 5:
        return STATUS[status]
    return STATUSES[status][1].lower() if 0 <= status < len(STATUSES) else "error"


def fault_table(ffi, agent_ids: Sequence[str], cname: str, faults: Sequence[Fault]):
    """The C table of the faults, each checked: a kind of FAULTS and an agent of the problem."""
    table = ffi.new(f"{cname}_deploy_fault[]", max(len(faults), 1))
    index = {a: k for k, a in enumerate(agent_ids)}
    for row, (kind, agent, period, count) in zip(table, faults, strict=False):
        if kind not in FAULTS:
            raise SimulationError(f"unknown fault {kind!r} (choose one of: {', '.join(FAULTS)})")
        if agent not in index:
            raise SimulationError(f"fault {kind!r}: no agent {agent!r}")
        row.kind, row.agent, row.period, row.count = FAULTS[kind], index[agent], int(period), int(count)
    return table


def status_counts(counts: np.ndarray, agent_ids: Sequence[str]) -> dict[str, dict[str, int]]:
    """Per agent, how often each status other than OK came back from its calls, by name."""
    rows = counts.reshape(len(agent_ids), len(STATUSES))
    return {a: {STATUSES[s][1].lower(): int(n) for s, n in enumerate(row) if n and s}
            for a, row in zip(agent_ids, rows, strict=True)}


def describe_agent_status(design, status: int, t: float, agent_index: int, index: int, value: float):
    """The stop reason of a deployment run: the simulation's, or the agent's own status by its C name (a sensor
    sample out of range, a stale message, ...), naming the agent and the component."""
    if 5 <= status < len(STATUSES):
        info = describe_violation(design, 4, t, agent_index, index, value)
        _code, name, meaning = STATUSES[status]
        agent = info["agent"]
        info["kind"] = name.lower()
        info["message"] = (f"t = {t:.6g}: agent {agent} reported STLGEN_{name} ({meaning})"
                           + (f", component {index}" if index >= 0 else ""))
        return info
    return describe_violation(design, status, t, agent_index, index, value)
