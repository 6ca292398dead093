"""The README's demo figures (Section 5, the case study end to end): runs ``stlgen demo`` into a temporary folder
and writes what the README's "What the demo shows" block prints into ``OUT_DIR/demo.json``, with the date, the
machine and the versions: the certified step, each task's robustness on the true states and its conjuncts' minima
over T_wdw, the observer's largest ||x~|| / delta, the loop's time and the stages' times.

    python benchmarks/demo_figures.py OUT_DIR

``benchmarks/readme_figures.py --write`` then renders the README's block from it; ``tests/benchmarks/
test_readme_figures.py`` checks that the README shows what the file holds, and that a fresh strict run of the case
study gives the file's robustness figures.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from case_study import machine

from stlgen.files.atomic import atomic_write
from stlgen.workflows.demo import run_demo


def demo_figures(report: dict) -> dict:
    """The figures of the README's demo block, from a demo's report.json."""
    tasks = {a: {"satisfied": t["satisfied"], "robustness": t["min_robustness"], "window": t["window"],
                 "conjuncts": [{"min_robustness": c["min_robustness"], "estimated": c["estimated"]}
                               for c in t["conjuncts"]]}
             for a, t in report["tasks"].items()}
    timings = report["timings_s"]
    return {"dt": report["dt"], "t_end": report["t_end"], "seed": report["seed"], "steps": report["steps_done"],
            "method": report["method"], "status": report["status"], "loop_wall_s": report["wall_time_s"],
            "observer_max_error_ratio": report["observer_check"]["max_error_ratio"], "tasks": tasks,
            "step_size": {k: report["step_size"][k] for k in ("recommended_dt", "message")},
            "demo_s": sum(timings.values()), "figures_s": timings.get("figures")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out_dir", type=Path, help="folder for demo.json")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        ok = run_demo(Path(tmp) / "demo", echo=lambda line: print(line, file=sys.stderr))
        report = json.loads((Path(tmp) / "demo" / "report.json").read_text())
    out = {"machine": machine(), "command": "python3 -m stlgen demo", "all_satisfied": ok, **demo_figures(report)}
    args.out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write(args.out_dir / "demo.json", (json.dumps(out, indent=2) + "\n").encode())
    print(f"wrote {args.out_dir / 'demo.json'}")


if __name__ == "__main__":
    main()
