"""Scalable scenarios: problems of any size on a chain, a ring or a 2-D grid, written as ordinary spec data.

For benchmarks and tests ("Speed and scale"). :func:`scenario` returns plain data in the YAML format of
:mod:`stlgen.spec.reader`; :func:`scenario_problem` reads it through :func:`stlgen.spec.reader.load_spec_text`, so
scenarios go
through the same loader as a user's file; :func:`write_scenario` writes it (``stlgen scenario``).

Communication graph G_C: ``chain`` (i -- i+1), ``ring`` (the chain and N -- 1) or ``grid`` (row-major on
ceil(sqrt N) columns, right and down neighbours, the last row possibly short). The task assignment is shaped by
Sections 2.2-2.4 of the paper:

- the agents are cut into short **segments** of consecutive, communicating agents (at most three; never across a
  row of the grid or between agents of different state dimension). Every agent's task holds it in a disc around
  its target (a squared ball, "containment"); every agent but the first of its segment also keeps a formation
  offset to its predecessor, a communication neighbour (a squared relative ball towards the lower index). These
  are the edges of G_T cap G_C, so each segment is one cluster C_l, and intra-cluster task neighbours communicate
  (Assumption 4);
- the second agent of a segment also keeps an offset to an agent exactly ``hops`` communication hops away in an
  earlier segment: i - hops on the chain and the ring; on the grid the agent ``hops`` rows up, or else i - hops.
  It does not hear that agent, so the k-hop observer estimates it (k = hops, eq. (selection of k)) and the
  predicate is tightened (Example 1). Every task edge points to a lower index, so G_T and the cluster-induced
  graph G' are acyclic (Assumption 3, Remark 1). ``hops = 1`` gives no estimated predicates (k = 1).

So there are three task shapes -- first of a segment (containment), middle (containment and formation), with an
estimated neighbour (containment, formation, estimated offset) -- and, per dynamics model and boundary position,
the number of distinct kernels stays bounded as N grows (agents of one structure share a kernel,
:mod:`stlgen.laws.kernels`).

``heterogeneous`` mixes in other models: every third agent (on the grid every third column) a single integrator
x' = u or a damped linear model with a constant, non-orthogonal input matrix, and every fourth block of nine agents
(on the grid every fourth band of three rows) a 3-D model whose input matrix rotates with its third state. All
satisfy Assumption 1 (f, g locally Lipschitz, g g^T positive definite); the others use the paper's 2-D model
(Section 5). A predicate relates two agents only if their states have the same dimension, so the 3-D blocks keep
formations and estimated offsets among themselves, and 2-D agents estimate 3-D ones and the other way round.

Numbers: targets on a circle, initial states at or just outside their discs, disturbance |w| <= 1 held per step,
t_end 1.5 s, dt 1e-4, tasks G[0.8, 1.2], observer decay 10 and floor 0.02 as in the case study. Observers run for
the agents some task estimates (``observer_scope: task``, the default), by all their k-hop neighbours; each of
those initial estimates is given explicitly, within 0.3 per component of the truth (Assumption 8). When the
structure makes the observer's error bound large (many estimators, small lambda_min(M_r): large ``hops``, above all
on the grid), every length is scaled up so that the tightening leaves room (:func:`_geometry_scale`).
All draws come from generators keyed by (seed, agent): the same arguments give the same YAML text.

What passes: the strict design for every size tried (N = 5 ... 5000 with hops = 2; N <= 1000 with hops 1 ... 6).
The compiled closed loop at dt = 1e-4 satisfies every task for hops <= 3 on the grid and hops <= 4 on the chain
and the ring (tried up to N = 200). With larger hops the geometry is scaled up (factor 2.7 for the grid at hops
4), the paper's unstable drift then moves the estimated agents faster than the k-hop observer, which has no model
of x_r, can follow at this step size, and an observer funnel is left in the first tens of milliseconds.
"""
from __future__ import annotations

import os
from pathlib import Path

from stlgen.errors import LimitError, SpecError
from stlgen.files.atomic import atomic_write
from stlgen.limits import MAX_AGENTS, MAX_SPEC_BYTES
from stlgen.problem.problem import Problem
from stlgen.spec.reader import load_spec_text
from stlgen.spec.scenario_geometry import (
    DISTURBANCE_BOUND,
    ESTIMATED_BOUND,
    FORMATION_BOUND,
    KINDS,
    MODELS,
    OBSERVER,
    SIMULATION,
    SMOOTHNESS,
    TARGET_BOUND,
    WINDOW,
    _dimension,
    _distances,
    _estimate,
    _geometry_scale,
    _initial_state,
    _layout,
    _offset,
    _round,
    _target,
    _vector,
)
from stlgen.spec.yaml_emit import _emit

__all__ = ["KINDS", "MODELS", "scenario", "scenario_name", "scenario_text", "scenario_problem", "write_scenario"]


def _check_arguments(kind: str, agents: int, hops: int, seed: int) -> None:
    if kind not in KINDS:
        raise SpecError(f"scenario kind {kind!r} is not one of {', '.join(KINDS)}")
    if isinstance(agents, bool) or not isinstance(agents, int) or agents < 1:
        raise SpecError(f"scenario: the number of agents must be an integer >= 1, got {agents!r}")
    if kind == "ring" and agents < 3:
        raise SpecError(f"scenario: a ring needs at least 3 agents, got {agents}")
    if isinstance(hops, bool) or not isinstance(hops, int) or hops < 1:
        raise SpecError(f"scenario: hops must be an integer >= 1, got {hops!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise SpecError(f"scenario: the seed must be an integer in [0, 2^63), got {seed!r}")


# ----------------------------------------------------------------------------------------------------------
# The spec
# ----------------------------------------------------------------------------------------------------------
def scenario_name(kind: str, agents: int, *, hops: int = 2, heterogeneous: bool = False, seed: int = 0) -> str:
    return f"{kind}{agents}_h{hops}{'_het' if heterogeneous else ''}_s{seed}"


def scenario(kind: str, agents: int, *, hops: int = 2, heterogeneous: bool = False, seed: int = 0) -> dict:
    """The spec of a scenario as plain data (the YAML structure of :mod:`stlgen.spec.reader`).

    ``kind``: the communication graph, ``chain`` (i -- i+1), ``ring`` (the chain and N -- 1) or ``grid``
    (row-major on ceil(sqrt N) columns, right and down neighbours); ``agents``: N; ``hops``: the distance of the
    estimated task neighbours (k of the observer; 1 means no estimation); ``heterogeneous``: mix in other models.
    """
    _check_arguments(kind, agents, hops, seed)
    lay = _layout(kind, agents, hops, heterogeneous)
    n = lay.n
    a, b = WINDOW

    # k (eq. (selection of k)) and the estimators of each agent some task estimates: every agent at distance
    # 2..k (design.observer_scope "task", the default)
    needed = sorted({j for j in lay.estimated if j is not None})
    k = hops if needed else 1
    estimators = {}
    for r in needed:
        estimators[r] = sorted(i for i, d in _distances(lay.adjacency, r, k).items() if d >= 2)
    scale = _geometry_scale(lay, estimators)

    centers = {i: _target(i, _dimension(lay.models[i - 1]), scale) for i in range(1, n + 1)}
    x0 = {i: _initial_state(seed, i, centers[i], scale) for i in range(1, n + 1)}
    bounds = [_round(scale * scale * v) for v in (TARGET_BOUND, FORMATION_BOUND, ESTIMATED_BOUND)]

    agent_specs = []
    for i in range(1, n + 1):
        parts = [f"norm(x[{i}] - {_vector(centers[i])})^2 <= {bounds[0]!r}"]
        j = lay.formation[i]
        if j is not None:
            parts.append(f"norm(x[{i}] - x[{j}] - {_vector(_offset(centers[i], centers[j]))})^2 <= {bounds[1]!r}")
        j = lay.estimated[i]
        if j is not None:
            parts.append(f"norm(x[{i}] - x[{j}] - {_vector(_offset(centers[i], centers[j]))})^2 <= {bounds[2]!r}")
        agent_specs.append({
            "id": i,
            "model": lay.models[i - 1],
            "initial_state": x0[i],
            "task": f"G[{a:g},{b:g}]( " + " & ".join(parts) + " )",
        })

    # every initial estimate the observers need, close to the truth
    explicit = [
        {"estimator": i, "estimated": r, "value": _estimate(seed, i, r, x0[r])}
        for i, r in sorted((i, r) for r in needed for i in estimators[r])
    ]

    used = sorted(set(lay.models), key=list(MODELS).index)
    spec: dict = {
        "name": scenario_name(kind, agents, hops=hops, heterogeneous=heterogeneous, seed=seed),
        "models": {m: MODELS[m] for m in used},
        "agents": agent_specs,
        "communication": [list(e) for e in lay.edges],
        "initial_estimates": {"default": "own", "explicit": explicit} if explicit else {"default": "own"},
        "disturbance": {"kind": "uniform", "bound": DISTURBANCE_BOUND, "seed": seed, "hold": None},
        "simulation": dict(SIMULATION),
        "design": {"smoothness": SMOOTHNESS, "observer": dict(OBSERVER)},
    }
    return spec


def scenario_text(kind: str, agents: int, *, hops: int = 2, heterogeneous: bool = False, seed: int = 0) -> str:
    """The scenario as YAML text (deterministic: the same arguments give the same text)."""
    spec = scenario(kind, agents, hops=hops, heterogeneous=heterogeneous, seed=seed)
    header = (
        f"# stlgen scenario: {kind}, N = {agents}, hops = {hops}, "
        f"{'heterogeneous' if heterogeneous else 'homogeneous'}, seed = {seed}\n"
        "# generated by stlgen.spec.scenarios (`stlgen scenario`); the format is that of stlgen.spec.reader "
        "(docs/spec-format.md)\n"
    )
    return header + _emit(spec)


def scenario_problem(kind: str, agents: int, *, hops: int = 2, heterogeneous: bool = False, seed: int = 0) -> Problem:
    """The scenario as a :class:`~stlgen.problem.problem.Problem`, read through the spec loader."""

    text = scenario_text(kind, agents, hops=hops, heterogeneous=heterogeneous, seed=seed)
    name = scenario_name(kind, agents, hops=hops, heterogeneous=heterogeneous, seed=seed)
    return load_spec_text(text, filename=f"<scenario {name}>")


def write_scenario(kind: str, agents: int, out_file: "str | os.PathLike[str]", **kw) -> Path:
    """Write the scenario's YAML to ``out_file`` atomically (temporary file, then rename); returns the path."""
    if isinstance(agents, int) and not isinstance(agents, bool) and agents > MAX_AGENTS:
        raise LimitError(f"scenario: {agents} agents, more than the limit of {MAX_AGENTS}")
    text = scenario_text(kind, agents, **kw)
    size = len(text.encode("utf-8"))
    if size > MAX_SPEC_BYTES:  # never write a spec that stlgen would refuse to read
        raise LimitError(f"scenario: {agents} agents make a spec of {size / 2**20:.1f} MiB, more than the limit of "
                         f"{MAX_SPEC_BYTES // 2**20} MiB a spec may have")
    path = Path(out_file)
    atomic_write(path, text.encode("utf-8"))
    return path
