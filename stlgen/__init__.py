"""stlgen: a symbolic code-generating controller compiler for multi-agent systems under STL specifications.

Implements Zaccherini, Liu & Dimarogonas, "Observer-based Control of Multi-agent Systems under STL
Specifications": the decentralized k-hop Prescribed Performance State Observer, the robustness tightening by
its guaranteed error bounds, and the decentralized funnel controller, compiled to per-agent embedded C.

The pipeline, one stage per subpackage, each a function from one immutable value to the next::

    load_spec -> Problem -> analyse -> Analysis -> design -> Design -> build_laws -> SystemLaws
      -> generate -> GeneratedCode -> build -> BuiltModule -> run_compiled -> SimulationResult -> verify

(``compile_problem`` runs analyse ... build in one call; ``run_reference`` and ``check_design`` are the independent
sympy/numpy/scipy checks). The names below are loaded on first use (PEP 562), so ``stlgen --help`` imports no CasADi.
Three stages share their name with their subpackage and are imported from it: ``from stlgen.design import design``,
``from stlgen.build import build``, ``from stlgen.verify import verify``.
"""
from __future__ import annotations

from importlib import import_module
from typing import Any

__version__ = "0.1.0"

#: public name -> the module that defines it
_API = {
    "stl": "stlgen.stl",
    "Problem": "stlgen.problem.problem", "Task": "stlgen.problem.problem",
    "Agent": "stlgen.problem.agent", "make_agent": "stlgen.problem.agent",
    "Disturbance": "stlgen.problem.disturbance", "SimulationSettings": "stlgen.problem.settings",
    "DesignOptions": "stlgen.problem.options", "ObserverOptions": "stlgen.problem.options",
    "TaskDesign": "stlgen.problem.options", "ConjunctFunnel": "stlgen.problem.options",
    "Network": "stlgen.problem.network", "Link": "stlgen.problem.network",
    "load_spec": "stlgen.spec.reader", "load_spec_text": "stlgen.spec.reader",
    "analyse": "stlgen.analysis.graphs", "Analysis": "stlgen.analysis.graphs",
    "Design": "stlgen.design.assembly",
    "build_laws": "stlgen.laws.kernels", "generate": "stlgen.codegen.generate",
    "compile_problem": "stlgen.pipeline", "Compiled": "stlgen.pipeline",
    "run_compiled": "stlgen.sim.compiled", "run_compiled_batch": "stlgen.sim.compiled",
    "run_deployment": "stlgen.sim.deployment", "SimulationResult": "stlgen.sim.result",
    "Verification": "stlgen.verify.verdict",
    "certify_step_size": "stlgen.verify.certify",
    "run_reference": "stlgen.reference.simulate", "check_design": "stlgen.reference.design_check",
    "run_montecarlo": "stlgen.montecarlo.driver", "network_design": "stlgen.design.network.verdict",
    "StlgenError": "stlgen.errors", "SpecError": "stlgen.errors", "AssumptionError": "stlgen.errors",
    "BuildError": "stlgen.errors", "SimulationError": "stlgen.errors", "OutputError": "stlgen.errors",
}
__all__ = ["__version__", *_API]


def __getattr__(name: str) -> Any:
    if name not in _API:
        raise AttributeError(f"module 'stlgen' has no attribute {name!r}")
    module = import_module(_API[name])
    value = module if module.__name__ == f"stlgen.{name}" else getattr(module, name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
