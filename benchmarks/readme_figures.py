"""The README's measured figures, rendered from the benchmarks' results files (``benchmarks/results/*.json``, each
with the date, the machine and the versions it was measured with). Every block of the README between
``<!-- figures:NAME ... -->`` and ``<!-- /figures:NAME -->`` is the rendering of one file here, so a figure in the
README is a figure of a results file: ``tests/benchmarks/test_readme_figures.py`` fails when they differ.

    python benchmarks/readme_figures.py            # print the blocks
    python benchmarks/readme_figures.py --write    # rewrite the README's blocks (atomically)

The results files are written by: demo.json ``benchmarks/demo_figures.py``, case_study.json
``benchmarks/case_study.py``, parity_case_study.json ``benchmarks/parity_case_study.py``, montecarlo.json
``benchmarks/montecarlo_throughput.py``, montecarlo_cli.json ``benchmarks/montecarlo_cli.py``, montecarlo_jax.json
``benchmarks/montecarlo_jax.py``, scale.json ``benchmarks/scale.py`` (each takes the results folder as its argument).
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
README = ROOT / "README.md"


def _load(name: str) -> dict:
    return json.loads((RESULTS / name).read_text())


def _measured(m: dict, script: str) -> str:
    """Where and when: ``measured 2026-12-23 on AMD EPYC (AVX2, 2 cores), gcc 12.2.0, CasADi 3.8.2, load 8-14``."""
    gcc = m.get("gcc", "").split(")")[-1].strip() or m.get("gcc", "")
    load = m.get("load_average") or []
    span = f", load average {min(load):.0f}-{max(load):.0f}" if load else ""
    return (f"`{script}`, measured {m['date'][:10]} on {m['cpu']} ({m['simd']}, {m['cores']} cores), gcc {gcc}, "
            f"CasADi {m['casadi']}, numpy {m['numpy']}{span}")


def demo_block() -> str:
    d = _load("demo.json")
    rows = ["| task | satisfied | robustness (true states) | conjunct minima on T_wdw (* uses estimates) |",
            "|---|---|---|---|"]
    for agent, t in d["tasks"].items():
        conj = ", ".join(f"{c['min_robustness']:.3f}{'*' if c['estimated'] else ''}" for c in t["conjuncts"])
        rows.append(f"| phi_{agent} | {'yes' if t['satisfied'] else 'no'} | {t['robustness']:.4g} | {conj} |")
    step = d["step_size"]["message"].split(";")[0]
    loop_ms = d["loop_wall_s"] * 1e3
    return "\n".join([
        f"{_measured(d['machine'], 'python3 benchmarks/demo_figures.py OUT_DIR')}: seed {d['seed']}, "
        f"over [0, {d['t_end']:g}]; {step}.", "", *rows, "",
        f"Observer: max over t, i, r of ||x_tilde_r^i|| / delta_r^i = {d['observer_max_error_ratio']:.3f} (< 1). "
        f"The compiled simulation ran the {d['steps']:,} {d['method'].upper()} steps in {loop_ms:.0f} ms "
        f"({loop_ms * 1e3 / d['steps']:.1f} us/step); the whole demo took {d['demo_s']:.0f} s, "
        f"{d['figures_s']:.0f} s of it drawing the figures."])


def case_study_block() -> str:
    d = _load("case_study.json")
    rows = ["| observer scope, gain | stlgen strict | stlgen fast | CasADi codegen loop -O3 / fast flags | "
            "mapaccum | peer / stlgen (strict, fast) |", "|---|---|---|---|---|---|"]
    for r in d["results"]:
        us = {k: v["min_us"] for k, v in r["us_per_step"].items()}
        q = r["ratios"]
        rows.append(
            f"| {r['scope']}, {r['gain']} | {us['stlgen strict']:.2f} | {us['stlgen fast']:.2f} | "
            f"{us['CasADi codegen loop (-O3)']:.2f} / {us['CasADi codegen loop (fast flags)']:.2f} | "
            f"{us['CasADi mapaccum RK4 (interpreted)']:.1f} | "
            f"{q['CasADi codegen loop (-O3) / stlgen strict']:.2f}x, "
            f"{q['CasADi codegen loop (fast flags) / stlgen fast']:.2f}x |")
    return "\n".join([f"{_measured(d['machine'], 'python3 benchmarks/case_study.py OUT_DIR')}; us per RK4 step "
                      f"of dt = 1e-4, min of repeated runs (CPU time):", "", *rows])


def parity_block() -> str:
    d = _load("parity_case_study.json")
    diff, ratio = d["max_abs_difference"], d["reference_over_sensitivity"]
    return (f"{_measured(d['machine'], 'PYTHONPATH=. python3 benchmarks/parity_case_study.py OUT_DIR')}: over "
            f"[0, 2.5] at dt = {d['dt']:g}, max |reference - C| is {diff['x']:.2g} in x, {diff['xhat']:.2g} in "
            f"x_hat, {diff['u']:.2g} in u: {ratio['x']:.2g}, {ratio['xhat']:.2g} and {ratio['u']:.2g} times the "
            "deviation of the sensitivity run (every transcendental one ulp off; the test allows 16 times).")


def montecarlo_block() -> str:
    d = _load("montecarlo.json")
    strict, fast = d["profiles"]["strict"], d["profiles"]["fast"]
    rows = ["| B | fast: runs / s / core | fast: per run / single loop | fast: us per run-step | "
            "strict: runs / s / core | strict: per run / single loop |", "|---|---|---|---|---|---|"]
    for f, s in zip(fast["rows"], strict["rows"], strict=True):
        rows.append(f"| {f['B']} | {f['runs_per_s_per_core']:.1f} | {f['per_run_over_single_loop_cpu']:.2f} | "
                    f"{f['us_per_run_step_cpu']:.2f} | {s['runs_per_s_per_core']:.1f} | "
                    f"{s['per_run_over_single_loop_cpu']:.2f} |")
    return "\n".join([
        f"{_measured(d['machine'], 'python3 benchmarks/montecarlo_throughput.py OUT_DIR')}: the case study's runs "
        f"of different seeds, B runs per C call, one process, verification included; a single run's loop is "
        f"{fast['single_loop_cpu_s_min'] * 1e3:.1f} ms (fast) / {strict['single_loop_cpu_s_min'] * 1e3:.1f} ms "
        "(strict) CPU:", "", *rows])


def montecarlo_cli_block() -> str:
    d = _load("montecarlo_cli.json")
    runs, loop = d["runs"], d["single_loop_cpu_s"]
    campaigns = sorted(r[0] for r in d["repeats"])
    median = campaigns[len(campaigns) // 2]
    return (f"{_measured(d['machine'], 'python3 benchmarks/montecarlo_cli.py OUT_DIR')}: `stlgen montecarlo "
            f"examples/zaccherini2025.yaml --runs {runs} --jobs 1`, {len(campaigns)} times; one run's loop "
            f"{loop * 1e3:.1f} ms CPU; the campaign (its own line: the runs, their verification, the rows) "
            f"{campaigns[0]:.2f} s at best, {median:.2f} s median, {campaigns[-1]:.2f} s at worst: "
            f"**{d['campaign_per_run_over_single_loop']:.3f}x** of the loop per run at best, "
            f"{median / runs / loop:.3f}x median, {campaigns[-1] / runs / loop:.3f}x at worst; the whole command "
            f"(start-up, design, build-cache lookup, histogram) {d['command_per_run_over_single_loop']:.2f}x.")


def jax_block() -> str:
    d = _load("montecarlo_jax.json")
    rows = ["| observer scope | B | JAX jit | JAX jit + vmap | stlgen strict | stlgen fast | "
            "JAX / stlgen strict, fast | JAX vmap / stlgen strict, fast |", "|---|---|---|---|---|---|---|---|"]
    for scope in d["scopes"]:
        for r in scope["rows"]:
            us = {k: v["min"] for k, v in r["us_per_run_step_cpu"].items()}
            a, b = r["jax_over_stlgen"], r["jax_vmap_over_stlgen"]
            rows.append(f"| {scope['scope']} | {r['B']} | {us['jax']:.2f} | {us['jax_vmap']:.2f} | {us['strict']:.2f} |"
                        f" {us['fast']:.2f} | {a['strict']:.1f}x, {a['fast']:.1f}x | {b['strict']:.1f}x, "
                        f"{b['fast']:.1f}x |")
    scope = d["scopes"][0]
    return "\n".join([
        f"{_measured(d['machine'], 'python3 benchmarks/montecarlo_jax.py OUT_DIR')}, jax {d['machine']['jax']}: "
        f"us per run-step (CPU time, JAX compile excluded), {scope['steps']:,} steps of dt = {scope['dt']:g}, gain "
        f"`{scope['gain']}`:", "", *rows])


def scale_block() -> str:
    d = _load("scale.json")
    rows = ["| N | analysis + design | laws + codegen | compile (strict) | C size | peak RSS (Python / gcc) | "
            "strict ns per agent-step (exp-eq.) | fast ns per agent-step (exp-eq.) |",
            "|---|---|---|---|---|---|---|---|"]
    for r in d["rows"]:
        rows.append(
            f"| {r['agents']} | {r['analysis_design_s']:.2f} s | {r['laws_codegen_s']:.2f} s | "
            f"{r['compile_s']:.2f} s | "
            f"{r['c_bytes'] / 1000:.0f} kB | {r['peak_rss_mb']:.0f} / {r['peak_rss_compiler_mb']:.0f} MB | "
            f"{r['strict_ns_per_agent_step']:.0f} ({r['strict_exp_equivalents_per_agent_step']:.0f}) | "
            f"{r['fast_ns_per_agent_step']:.0f} ({r['fast_exp_equivalents_per_agent_step']:.0f}) |")
    return "\n".join([
        f"{_measured(d['machine'], 'python3 benchmarks/scale.py OUT_DIR')}: {d['kind']} scenarios, "
        f"{d['horizon_s']:g} s at dt = 1e-4, libm calibration {d['summary']['ns_per_exp']:.2f} ns per scalar exp:",
        "", *rows])


BLOCKS: dict[str, Callable[[], str]] = {
    "demo": demo_block, "case-study": case_study_block, "parity": parity_block, "montecarlo": montecarlo_block,
    "montecarlo-cli": montecarlo_cli_block, "jax": jax_block, "scale": scale_block,
}


def _pattern(name: str) -> re.Pattern:
    return re.compile(rf"(<!-- figures:{re.escape(name)} [^\n]*-->\n)(.*?)(<!-- /figures:{re.escape(name)} -->)",
                      re.S)


def readme_blocks(text: str) -> dict[str, str]:
    """The README's figure blocks by name (only those present)."""
    out = {}
    for name in BLOCKS:
        m = _pattern(name).search(text)
        if m:
            out[name] = m.group(2).removesuffix("\n")
    return out


def rewrite(text: str) -> str:
    for name, render in BLOCKS.items():
        text = _pattern(name).sub(lambda m, r=render: m.group(1) + r() + "\n" + m.group(3), text)
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true", help="rewrite the README's blocks")
    args = ap.parse_args()
    if not args.write:
        for name, render in BLOCKS.items():
            print(f"<!-- figures:{name} -->\n{render()}\n")
        return
    sys.path.insert(0, str(ROOT))
    from stlgen.files.atomic import atomic_write

    atomic_write(README, rewrite(README.read_text()).encode())
    print(f"rewrote {len(readme_blocks(README.read_text()))} figure blocks of {README}")


if __name__ == "__main__":
    main()
