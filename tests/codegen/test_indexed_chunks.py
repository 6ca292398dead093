"""An indexed lane kernel (a single run's large lane groups, stlgen.codegen.lanes) runs in chunks through contiguous
buffers on a target without AVX-512 (no vector scatter: gcc would leave the loop scalar) and in place with it. Both
forms perform the same operations on the same values, so a run gives the same bits either way
(docs/performance.md, "Indexed kernels without AVX-512")."""
from __future__ import annotations

import numpy as np
import pytest

from stlgen.build import compile as build_compile
from stlgen.build.compile import build
from stlgen.codegen.flags import STRICT_FLAGS
from stlgen.pipeline import compile_problem
from stlgen.sim.compiled import run_compiled
from stlgen.spec.scenarios import scenario_problem

#: the x86-64 baseline (no AVX-512, so the chunked form), and this machine's widest vectors with the direct loop
CHUNKED = tuple("-march=x86-64" if f == "-march=native" else f for f in STRICT_FLAGS)
DIRECT = (*STRICT_FLAGS, "-DSTLGEN_INDEXED_DIRECT")


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """A chain of 20 agents: its task and actuation groups have 16 slots or more, so a single run uses indexed
    kernels."""
    return compile_problem(scenario_problem("chain", 20), cache_dir=tmp_path_factory.mktemp("cache"), do_build=False)


def _run(comp, flags, name, tmp_path, monkeypatch) -> np.ndarray:
    monkeypatch.setitem(build_compile.PROFILES, name, flags)
    built = build(comp.code, profile=name, cache_dir=tmp_path)
    r = run_compiled(comp.design, built, t_end=0.3, save_every=25)
    assert r.status == "ok", r.status
    return np.concatenate([r.t[:, None]] + [r.x[a] for a in comp.code.layout.agents]
                          + [r.u[a] for a in comp.code.layout.agents], axis=1)


def test_the_chain_has_indexed_kernels_with_a_chunked_form(chain):
    lanes = next(v for k, v in chain.code.files.items() if k.endswith("_lanes.c"))
    assert "_indexed(long lanes" in lanes and "_indexed_chunked(" in lanes
    assert "#if !defined(__AVX512F__) && !defined(STLGEN_INDEXED_DIRECT)" in lanes


def test_chunked_and_direct_indexed_kernels_give_the_same_bits(chain, tmp_path, monkeypatch):
    chunked = _run(chain, CHUNKED, "strict-chunked", tmp_path, monkeypatch)
    direct = _run(chain, DIRECT, "strict-direct", tmp_path, monkeypatch)
    assert chunked.shape == direct.shape
    assert np.array_equal(chunked.view(np.uint64), direct.view(np.uint64))
