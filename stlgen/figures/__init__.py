"""Figures: the paper's Fig. 2 (a)-(d) (:mod:`~stlgen.figures.paper`), the closed loop's funnels and observer
ratios (:mod:`~stlgen.figures.closed_loop`) and a design's funnels (:mod:`~stlgen.figures.design`), drawn from the
plain series of :mod:`~stlgen.figures.series` and :mod:`~stlgen.figures.funnel_series`."""
from stlgen.figures.closed_loop import closed_loop_figures, funnel_figures
from stlgen.figures.design import design_figures
from stlgen.figures.funnel_series import (
    DesignSeries,
    FunnelErrorSeries,
    FunnelSeries,
    ObserverRatioSeries,
    design_series,
    funnel_error_series,
    funnel_series,
    observer_ratio_series,
)
from stlgen.figures.paper import paper_figures
from stlgen.figures.series import (
    DISC_INSTANTS,
    DISC_MAX_FRACTION,
    Disc,
    ErrorSeries,
    EstimatedRobustnessSeries,
    TrajectorySeries,
    TrueRobustnessSeries,
    disc_instants,
    estimated_robustness_series,
    estimation_error_series,
    focus_agent,
    safe_name,
    trajectory_series,
    true_robustness_series,
)

__all__ = [
    "DISC_INSTANTS", "DISC_MAX_FRACTION", "DesignSeries", "Disc", "ErrorSeries", "EstimatedRobustnessSeries",
    "FunnelErrorSeries", "FunnelSeries", "ObserverRatioSeries", "TrajectorySeries", "TrueRobustnessSeries",
    "closed_loop_figures", "design_figures", "design_series", "disc_instants", "estimated_robustness_series",
    "estimation_error_series", "focus_agent", "funnel_error_series", "funnel_figures", "funnel_series",
    "observer_ratio_series", "paper_figures", "safe_name", "true_robustness_series", "trajectory_series",
]
