"""The pipeline, one stage after the other (spec -> analysis -> design -> laws -> C -> build -> simulate -> verify),
with the wall time of each stage. Each function takes the previous stage's value; nothing reaches back."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

from stlgen.analysis.graphs import Analysis, analyse
from stlgen.build.compile import BuiltModule, build
from stlgen.codegen.generate import GeneratedCode, generate
from stlgen.design.assembly import Design, design
from stlgen.laws.kernels import SystemLaws, build_laws
from stlgen.problem.problem import Problem


@dataclass
class Timings:
    """Seconds per stage, in the order they ran; ``progress`` (if given) is told the name of each stage as it
    starts (the command line prints it, so a long stage is never silent)."""

    stages: dict = field(default_factory=dict)
    progress: Callable[[str], None] | None = None

    def measure(self, name, fn, *args, **kwargs):
        if self.progress is not None:
            self.progress(name)
        start = time.perf_counter()
        value = fn(*args, **kwargs)
        self.stages[name] = self.stages.get(name, 0.0) + time.perf_counter() - start
        return value


@dataclass(frozen=True, eq=False)
class Compiled:
    problem: Problem
    analysis: Analysis
    design: Design
    laws: SystemLaws
    code: GeneratedCode
    built: BuiltModule | None

    @property
    def built_module(self) -> BuiltModule:
        """The compiled module, for the runs; a clear error when this was compiled with ``do_build=False``."""
        if self.built is None:
            raise ValueError(f"problem {self.problem.name!r} was compiled without a build (do_build=False): "
                             "there is no module to run")
        return self.built


def compile_problem(problem: Problem, *, timings: Timings | None = None, do_build: bool = True,
                    profile: str = "strict", cache_dir=None, embedded: bool | None = None,
                    precision: str = "double", target: str | None = None) -> Compiled:
    """check -> design -> laws -> generate (-> build). ``target``: what to build ("sim", the Runge-Kutta loop, in
    double; "deploy", the deployment harness of the agents' own files; default: "sim" in double, "deploy" in
    single precision)."""
    tm = timings if timings is not None else Timings()
    an = tm.measure("check", analyse, problem)
    dz = tm.measure("design", design, problem, an)
    laws = tm.measure("laws", build_laws, dz)
    code = tm.measure("generate", generate, laws, embedded=embedded, precision=precision)
    if target is None:
        target = "sim" if precision == "double" else "deploy"
    built = (tm.measure("build", build, code, target=target, profile=profile, cache_dir=cache_dir)
             if do_build else None)
    return Compiled(problem, an, dz, laws, code, built)
