"""The design options of a problem: the observer's funnel and gain (eq. (observer dynamics)), per-task and per-conjunct
funnel overrides (the control funnel gamma of eq. (funnel)) and the smoothness eta of the smooth minimum."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import casadi as ca

from stlgen.errors import SpecError


@dataclass(frozen=True)
class ObserverOptions:
    """Observer prescribed performance rho_r^i(t) = (rho0 - rho_inf) exp(-decay t) + rho_inf (Section 2.5).

    ``decay`` and ``floor`` (= rho_inf) are common to all estimators of the same agent r; rho0 is chosen per
    estimator from the initial estimates, ``rho0 = (1 + margin) max_c |xi_{r,c}^i(0)| + floor``
    (Assumption 9, second half), unless given. ``gain`` picks J(e): ``"derivative"`` (default) is
    d eps / d e = 2 / (1 - e^2), which the Lyapunov argument of the observer needs; ``"printed"`` is the text's
    ln(2 / (1 - e^2)) after eq. (observer dynamics), kept as an option: with coupled estimators it gives an indefinite
    cross term near |e| -> 1 (docs/design-rules.md).
    ``funnel`` replaces the exponential by any prescribed performance function t -> rho(t) (Definition 1: C^1,
    positive, bounded, bounded derivative; checked on the horizon), the same for every estimator of that agent;
    it must start above the initial consensus errors (Assumption 9), there is no automatic rho0 then.
    """

    decay: float = 10.0
    floor: float = 0.03
    margin: float = 0.1
    gain: str = "derivative"
    rho0: float | None = None
    funnel: "ca.Function | None" = None

    def __post_init__(self) -> None:
        if self.funnel is not None:
            f = self.funnel
            if not isinstance(f, ca.Function) or f.n_in() != 1 or f.n_out() != 1 or f.nnz_in(0) != 1 \
                    or f.nnz_out(0) != 1:
                raise SpecError("observer funnel must be a CasADi function t -> rho(t), one scalar in, one scalar out")
        if self.gain not in ("printed", "derivative"):
            raise SpecError(f"observer gain {self.gain!r} must be 'printed' or 'derivative'")
        if not self.decay >= 0:
            raise SpecError(f"observer decay {self.decay!r} must be >= 0")
        if not self.floor > 0:
            raise SpecError(f"observer floor {self.floor!r} must be > 0")
        if not self.margin > 0:
            raise SpecError(f"observer margin {self.margin!r} must be > 0")


@dataclass(frozen=True)
class ConjunctFunnel:
    """Explicit control-funnel parameters of one conjunct: gamma(t) = (gamma0 - gamma_inf) e^{-decay t} + gamma_inf.
    ``None`` means "auto-tune"."""

    gamma0: float | None = None
    gamma_inf: float | None = None
    decay: float | None = None


@dataclass(frozen=True)
class TaskDesign:
    """Explicit design choices for one agent's task; ``None`` fields are auto-tuned (Lindemann & Dimarogonas)."""

    rho_max: float | None = None
    t_star: float | None = None
    margin: float | None = None
    conjuncts: tuple[ConjunctFunnel, ...] = ()


@dataclass(frozen=True)
class DesignOptions:
    """Options of the design stage (:mod:`stlgen.design.assembly`).

    ``smoothness`` is eta of the smooth min; ``None`` (default) derives it per task so that ln(p)/eta takes at most
    a tenth of rho^max (:func:`stlgen.design.task.smoothness_for`). ``rho_max_fraction`` places rho^max at that
    fraction of rho^opt (raised toward rho^opt if the initial robustness lies above it). ``margin_fraction`` sets r
    as a fraction of rho^max - max rho^t over the window. ``initial_slack`` is the head room of Gamma(0) over the
    distance of the initial robustness from rho^max. ``observer_scope``: ``"task"`` (default) runs the k-hop PPSO
    only for the agents some task estimates (with all their k-hop estimators, which the consensus couples);
    ``"all"`` runs an estimator for every k-hop neighbour, as the paper states it. Both give the same estimates of
    the agents tasks use.
    """

    smoothness: float | None = None
    observer: ObserverOptions = ObserverOptions()
    observers: Mapping[str, ObserverOptions] = field(default_factory=dict)
    rho_max_fraction: float = 0.8
    margin_fraction: float = 0.25
    initial_slack: float = 1.0
    tasks: Mapping[str, TaskDesign] = field(default_factory=dict)
    observer_scope: str = "task"
    #: ``"auto"``: the Remark after Assumption 7's psi^Bound is added to a task that is not well-posed
    #: (:mod:`stlgen.design.psi_bound`); ``"none"``: such a task fails Assumption 7 (iii)
    psi_bound: str = "auto"

    def __post_init__(self) -> None:
        if self.smoothness is not None and not self.smoothness > 0:
            raise SpecError(f"smoothness eta {self.smoothness!r} must be > 0")
        if not 0 < self.rho_max_fraction < 1:
            raise SpecError(f"rho_max_fraction {self.rho_max_fraction!r} must be in (0, 1)")
        if not 0 < self.margin_fraction < 1:
            raise SpecError(f"margin_fraction {self.margin_fraction!r} must be in (0, 1)")
        if not self.initial_slack > 0:
            raise SpecError(f"initial_slack {self.initial_slack!r} must be > 0")
        if self.psi_bound not in ("auto", "none"):
            raise SpecError(f"psi_bound {self.psi_bound!r} must be 'auto' or 'none'")
        if self.observer_scope not in ("task", "all"):
            raise SpecError(f"observer_scope {self.observer_scope!r} must be 'task' or 'all'")

    def observer_for(self, estimated: str) -> ObserverOptions:
        return self.observers.get(estimated, self.observer)
