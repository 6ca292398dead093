"""The geometry of a scalable scenario: the communication graph of a chain, ring or grid, where the agents start, their
targets, formations and the estimated pairs, scaled so the tasks stay feasible as N grows."""
from __future__ import annotations

import hashlib
import math
import random
from collections import deque
from dataclasses import dataclass

import numpy as np

from stlgen.spec.yaml_emit import DIGITS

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
