"""Scalable scenarios: problems of any size on a chain, a ring or a 2-D grid, written as ordinary spec data.

For benchmarks and tests ("Speed and scale"). :func:`scenario` returns plain data in the YAML format of
:mod:`stlgen.spec`; :func:`scenario_problem` reads it through :func:`stlgen.spec.load_spec_text`, so scenarios go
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
the number of distinct kernels stays bounded as N grows (agents of one structure share a kernel, :mod:`stlgen.laws`).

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

import hashlib
import json
import math
import os
import random
import re
import tempfile
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from .errors import SpecError
from .model import Problem

__all__ = ["KINDS", "MODELS", "scenario", "scenario_name", "scenario_text", "scenario_problem", "write_scenario"]

#: communication graphs a scenario can have
KINDS = ("chain", "ring", "grid")

#: the dynamics models scenarios use, in the spec's ``models`` format
MODELS: dict[str, dict] = {
    # Section 5 of the paper: x' = f(x) + g(x) u with g a rotation by 0.5 x_2 (g g^T = I)
    "paper": {
        "state": ["p1", "p2"],
        "input": 2,
        "f": [
            "p1 + 2*p2 + 0.6*atan(p1) + 0.3*tanh(0.8*p2)",
            "3*p1 + 4*p2 + 0.5*sin(0.7*p1 + 0.2*p2) + 0.4*atan(0.5*p2)",
        ],
        "g": [["cos(0.5*p2)", "-sin(0.5*p2)"], ["sin(0.5*p2)", "cos(0.5*p2)"]],
    },
    # single integrator x' = u
    "integrator": {
        "state": ["p1", "p2"],
        "input": 2,
        "f": ["0", "0"],
        "g": [["1", "0"], ["0", "1"]],
    },
    # damped rotation, constant input matrix that is not orthogonal (g g^T = 1.09 I)
    "damped": {
        "state": ["p1", "p2"],
        "input": 2,
        "f": ["-0.8*p1 + 0.3*p2", "-0.3*p1 - 0.8*p2"],
        "g": [["1", "0.3"], ["-0.3", "1"]],
    },
    # a 3-D agent: planar position and a third state that turns its input (g g^T = I)
    "body3d": {
        "state": ["p1", "p2", "p3"],
        "input": 3,
        "f": ["-0.5*p1 + 0.3*sin(p3)", "-0.5*p2 + 0.3*cos(p3)", "-p3 + 0.2*atan(p1)"],
        "g": [["cos(0.5*p3)", "-sin(0.5*p3)", "0"], ["sin(0.5*p3)", "cos(0.5*p3)", "0"], ["0", "0", "1"]],
    },
}
_ALTERNATES_2D = ("integrator", "damped")

#: numbers of the tasks (squared radii) and of the run
SEGMENT = 3                # agents per segment (cluster)
TARGET_BOUND = 4.0         # ||x_i - c_i||^2 <= 4: containment, radius 2
FORMATION_BOUND = 4.0      # ||x_i - x_j - (c_i - c_j)||^2 <= 4, j the predecessor (communicating)
ESTIMATED_BOUND = 6.25     # ||x_i - x_j - (c_i - c_j)||^2 <= 6.25, j `hops` hops away (estimated)
WINDOW = (0.8, 1.2)        # G[0.8, 1.2]
INITIAL_OFFSET = (1.7, 2.5)  # ||x_i(0) - c_i|| drawn in this range: at or just outside the disc
ESTIMATE_ERROR = 0.3       # |x_hat_r^i(0) - x_r(0)| <= 0.3 per component
SIMULATION = {"t_end": 1.5, "dt": 1.0e-4, "save_every": 10, "method": "rk4"}
OBSERVER = {"decay": 10, "floor": 0.03}  # the derivative gain is stiffer on the floor (docs/design-rules.md)
SMOOTHNESS = 2.0           # eta
DISTURBANCE_BOUND = 1.0
DIGITS = 4


# ----------------------------------------------------------------------------------------------------------
# Structure: graph, segments, task partners
# ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Layout:
    """Agents 1..N: models, communication edges, segment of each agent, formation and estimated partners."""

    n: int
    models: tuple[str, ...]                 # models[i - 1] of agent i
    edges: tuple[tuple[int, int], ...]
    adjacency: tuple[tuple[int, ...], ...]  # adjacency[i] (index 0 unused)
    segment: tuple[int, ...]                # segment[i]
    position: tuple[int, ...]               # position of i in its segment (0 = first)
    formation: tuple[int | None, ...]       # predecessor i - 1 in the segment, or None
    estimated: tuple[int | None, ...]       # the agent `hops` hops away i keeps an offset to, or None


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


def _grid_width(n: int) -> int:
    return max(1, math.isqrt(n - 1) + 1) if n > 1 else 1


def _edges(kind: str, n: int) -> list[tuple[int, int]]:
    if kind == "grid":
        w = _grid_width(n)
        out = []
        for i in range(1, n + 1):
            if (i - 1) % w != w - 1 and i + 1 <= n:
                out.append((i, i + 1))
            if i + w <= n:
                out.append((i, i + w))
        return out
    out = [(i, i + 1) for i in range(1, n)]
    if kind == "ring":
        out.append((n, 1))
    return out


def _dimension(model: str) -> int:
    return len(MODELS[model]["state"])


def _model_of(kind: str, n: int, i: int, heterogeneous: bool) -> str:
    """The model of agent i: the paper's, or with ``heterogeneous``

    - on the chain and the ring: every fourth block of nine agents the 3-D model (so that 3-D agents keep
      formations and estimated offsets among themselves), elsewhere every third agent the integrator or the
      damped model, in turn;
    - on the grid: every fourth band of three rows the 3-D model, elsewhere every third column the integrator or
      the damped model, turning with the row. Neighbourhoods then repeat whatever the width.
    """
    if not heterogeneous:
        return "paper"
    if kind == "grid":
        row, col = divmod(i - 1, _grid_width(n))
        if (row // 3) % 4 == 3:
            return "body3d"
        return _ALTERNATES_2D[(row + col // 3) % 2] if col % 3 == 2 else "paper"
    if ((i - 1) // 9) % 4 == 3:
        return "body3d"
    return _ALTERNATES_2D[(i // 3 - 1) % 2] if i % 3 == 0 else "paper"


def _layout(kind: str, n: int, hops: int, heterogeneous: bool) -> _Layout:
    models = tuple(_model_of(kind, n, i, heterogeneous) for i in range(1, n + 1))
    dim = [0] + [_dimension(m) for m in models]
    edges = _edges(kind, n)
    adj: list[list[int]] = [[] for _ in range(n + 1)]
    for u, v in edges:
        adj[u].append(v)
        adj[v].append(u)
    # segments: consecutive communicating agents of the same dimension, at most SEGMENT long
    segment = [0] * (n + 1)
    position = [0] * (n + 1)
    formation: list[int | None] = [None] * (n + 1)
    seg = -1
    for i in range(1, n + 1):
        joins = (
            i > 1 and position[i - 1] + 1 < SEGMENT and (i - 1) in adj[i] and dim[i - 1] == dim[i]
        )
        if joins:
            segment[i], position[i], formation[i] = seg, position[i - 1] + 1, i - 1
        else:
            seg += 1
            segment[i], position[i] = seg, 0
    # the estimated partner: second agent of a segment, exactly `hops` hops away, in an earlier segment
    # (on the grid `hops` rows up, or else i - hops; the distance is checked: on a short ring i - hops is nearer)
    estimated: list[int | None] = [None] * (n + 1)
    if hops >= 2:
        steps = (hops * _grid_width(n), hops) if kind == "grid" else (hops,)
        for i in range(1, n + 1):
            if position[i] != 1:
                continue
            dist = None
            for step in steps:
                j = i - step
                if j < 1 or dim[j] != dim[i] or segment[j] >= segment[i]:
                    continue
                dist = dist or _distances(adj, i, hops)
                if dist.get(j) == hops:
                    estimated[i] = j
                    break
    return _Layout(n, models, tuple(edges), tuple(tuple(a) for a in adj), tuple(segment), tuple(position),
                   tuple(formation), tuple(estimated))


def _distances(adj, source: int, depth: int) -> dict[int, int]:
    """Shortest communication distances from ``source`` up to ``depth`` (breadth-first)."""
    dist = {source: 0}
    queue = deque([source])
    while queue:
        u = queue.popleft()
        if dist[u] == depth:
            continue
        for v in adj[u]:
            if v not in dist:
                dist[v] = dist[u] + 1
                queue.append(v)
    return dist


# ----------------------------------------------------------------------------------------------------------
# Numbers
# ----------------------------------------------------------------------------------------------------------
def _rng(seed: int, *keys) -> random.Random:
    """A generator per (seed, keys): draws for one agent do not depend on N or on the order of generation."""
    digest = hashlib.sha256(repr((int(seed),) + keys).encode()).digest()
    return random.Random(int.from_bytes(digest[:8], "big"))


def _round(v: float) -> float:
    r = round(float(v), DIGITS)
    return 0.0 if r == 0 else r  # no "-0.0"


def _target(i: int, n_dim: int, scale: float) -> list[float]:
    """c_i: targets on a circle of radius 1.5 (period 7), the 3-D agents' third component on a period of 5."""
    a = 2.0 * math.pi * (i % 7) / 7.0
    c = [1.5 * math.cos(a), 1.5 * math.sin(a)]
    if n_dim == 3:
        c.append(0.5 * math.cos(2.0 * math.pi * (i % 5) / 5.0))
    return [_round(scale * v) for v in c]


def _initial_state(seed: int, i: int, center: list[float], scale: float) -> list[float]:
    rng = _rng(seed, "x0", i)
    direction = [rng.gauss(0.0, 1.0) for _ in center]
    norm = math.sqrt(sum(v * v for v in direction)) or 1.0
    radius = scale * rng.uniform(*INITIAL_OFFSET)
    return [_round(c + radius * v / norm) for c, v in zip(center, direction, strict=True)]


def _estimate(seed: int, i: int, r: int, truth: list[float]) -> list[float]:
    rng = _rng(seed, "xhat0", i, r)
    return [_round(v + rng.uniform(-ESTIMATE_ERROR, ESTIMATE_ERROR)) for v in truth]


def _vector(v) -> str:
    return "[" + ", ".join(repr(float(x)) for x in v) + "]"


def _offset(a: list[float], b: list[float]) -> list[float]:
    return [_round(x - y) for x, y in zip(a, b, strict=True)]


def _geometry_scale(lay: _Layout, estimators: dict[int, list[int]]) -> float:
    """How much to enlarge targets, radii and initial offsets so the tightening leaves room (Assumptions 5, 7).

    In the window the observer's guaranteed bound is about its floor term, delta_r = sqrt(n_r m_r) floor /
    lambda_min(M_r) (m_r estimators of r, M_r = L_r + H_r as in the text after eq. (observer dynamics)). The
    tightening of the estimated conjunct, a squared ball of radius R_e, is about 2 R_e delta (Example 1); it
    must stay below about half of rho^opt of the conjunction, about the smallest bound B (less ln(p)/eta terms):
    2 R_e delta + ln(3)/eta <= (B - ln(2)/eta) / 2. With every length scaled by s (R_e = s sqrt(ESTIMATED_BOUND),
    B = s^2 min(TARGET_BOUND, FORMATION_BOUND)) that is a quadratic in s; take its root with 15 % to spare, and
    never less than 1. The design checks the result; this only makes it pass."""
    worst = 0.0
    for r, ests in estimators.items():
        index = {i: q for q, i in enumerate(ests)}
        near_r = set(lay.adjacency[r])
        m = np.zeros((len(ests), len(ests)))
        for i in ests:
            for nb in lay.adjacency[i]:
                if nb in index:        # a peer: L_r
                    m[index[i], index[i]] += 1.0
                    m[index[i], index[nb]] -= 1.0
                if nb in near_r:       # a common neighbour that hears r: H_r
                    m[index[i], index[i]] += 1.0
        lam = float(np.linalg.eigvalsh(m)[0])
        n_r = _dimension(lay.models[r - 1])
        worst = max(worst, math.sqrt(n_r * len(ests)) * OBSERVER["floor"] / lam)
    eta = SMOOTHNESS
    b0 = min(TARGET_BOUND, FORMATION_BOUND)
    slack = math.log(3.0) / eta + math.log(2.0) / (2.0 * eta)
    a = 2.0 * math.sqrt(ESTIMATED_BOUND) * worst
    root = (a + math.sqrt(a * a + 2.0 * b0 * slack)) / b0
    return max(1.0, math.ceil(115.0 * root) / 100.0)


# ----------------------------------------------------------------------------------------------------------
# The spec
# ----------------------------------------------------------------------------------------------------------
def scenario_name(kind: str, agents: int, *, hops: int = 2, heterogeneous: bool = False, seed: int = 0) -> str:
    return f"{kind}{agents}_h{hops}{'_het' if heterogeneous else ''}_s{seed}"


def scenario(kind: str, agents: int, *, hops: int = 2, heterogeneous: bool = False, seed: int = 0) -> dict:
    """The spec of a scenario as plain data (the YAML structure of :mod:`stlgen.spec`).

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


_PLAIN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_YAML_WORDS = {"null", "true", "false", "yes", "no", "on", "off", "y", "n", "nan", "inf"}


def _scalar(v) -> str:
    """One scalar in YAML (flow) syntax: ints, floats with a dot, null, quoted strings where needed."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        text = repr(v)
        return text if ("." in text and "e" not in text) else f"{v:.{DIGITS + 2}f}"
    if _PLAIN.fullmatch(v) and v.lower() not in _YAML_WORDS:
        return v
    return json.dumps(v)  # a JSON string is a YAML double-quoted scalar


def _flow(v) -> str:
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_flow(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list):
        return "[" + ", ".join(_flow(x) for x in v) + "]"
    return _scalar(v)


def _emit(spec: dict) -> str:
    """The spec as YAML. The small sections go through PyYAML; the long lists (agents, edges, estimates) are
    written one entry a line, which is much faster and keeps large files readable."""
    lines = []
    for key, value in spec.items():
        if key == "agents":
            lines.append("agents:")
            for a in value:
                lines.append(f"- id: {_scalar(a['id'])}")
                for k, x in a.items():
                    if k != "id":
                        lines.append(f"  {k}: {_flow(x)}")
        elif key == "communication":
            lines.append("communication:")
            lines += [f"- {_flow(e)}" for e in value]
        elif key == "initial_estimates":
            lines.append("initial_estimates:")
            lines.append(f"  default: {_scalar(value['default'])}")
            if "explicit" in value:
                lines.append("  explicit:")
                lines += [f"  - {_flow(e)}" for e in value["explicit"]]
        elif not isinstance(value, (dict, list)):
            lines.append(f"{key}: {_scalar(value)}")
        else:
            lines.append(yaml.safe_dump({key: value}, sort_keys=False, default_flow_style=None, width=1 << 16).rstrip())
    return "\n".join(lines) + "\n"


def scenario_text(kind: str, agents: int, *, hops: int = 2, heterogeneous: bool = False, seed: int = 0) -> str:
    """The scenario as YAML text (deterministic: the same arguments give the same text)."""
    spec = scenario(kind, agents, hops=hops, heterogeneous=heterogeneous, seed=seed)
    header = (
        f"# stlgen scenario: {kind}, N = {agents}, hops = {hops}, "
        f"{'heterogeneous' if heterogeneous else 'homogeneous'}, seed = {seed}\n"
        "# generated by stlgen.scenarios (`stlgen scenario`); the format is that of stlgen.spec (docs/spec-format.md)\n"
    )
    return header + _emit(spec)


def scenario_problem(kind: str, agents: int, *, hops: int = 2, heterogeneous: bool = False, seed: int = 0) -> Problem:
    """The scenario as a :class:`~stlgen.model.Problem`, read through the spec loader."""
    from .spec import load_spec_text

    text = scenario_text(kind, agents, hops=hops, heterogeneous=heterogeneous, seed=seed)
    name = scenario_name(kind, agents, hops=hops, heterogeneous=heterogeneous, seed=seed)
    return load_spec_text(text, filename=f"<scenario {name}>")


def write_scenario(kind: str, agents: int, out_file: "str | os.PathLike[str]", **kw) -> Path:
    """Write the scenario's YAML to ``out_file`` atomically (temporary file, then rename); returns the path."""
    text = scenario_text(kind, agents, **kw)
    path = Path(out_file)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)  # mkstemp makes it private; a spec is an ordinary file
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path
