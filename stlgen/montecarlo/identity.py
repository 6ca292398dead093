"""A Monte Carlo campaign's identity: what ``campaign.json`` records, when ``--resume`` may continue a campaign,
and which ``runs/run_<k>.json`` files belong to it.

Two campaigns are the same one when every setting that changes a run is the same: the spec (its SHA-256 covers the
agents, the network, the disturbance and the design options), the base seed, the perturbation of the initial
values, the step and the horizon, the integrator, the compile profile, the precision, the exchange period of the
deployment, and the generated code. ``campaign.json`` records them with a campaign id; every ``runs/run_<k>.json``
and the summary carry that id (:func:`stlgen.files.result_set.load_results` refuses a folder whose files carry
another), and ``--resume`` under other settings is a named :class:`~stlgen.errors.SimulationError`.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from stlgen.errors import OutputError, SimulationError
from stlgen.files.safe_open import read_regular
from stlgen.montecarlo.output import read_rows
from stlgen.rng import run_seed

__all__ = ["campaign_record", "of_campaign", "previous_campaign", "resumed_rows"]

RECORD_BYTES = 2**20  # campaign.json
RUN_RECORD_BYTES = 2**24  # one runs/run_<k>.json


def campaign_record(spec_path: Path, text: str, *, base_seed, vary_initial, dt, t_end, profile, precision,
                    exchange_period, method, code_hash) -> dict:
    """What makes two campaigns the same one (``campaign.json``, without its campaign id)."""
    return {"spec": str(spec_path), "spec_sha256": hashlib.sha256(text.encode()).hexdigest(),
            "base_seed": int(base_seed), "vary_initial": float(vary_initial), "dt": dt, "t_end": t_end,
            "profile": profile, "precision": precision, "exchange_period": exchange_period, "method": method,
            "code_sha256": code_hash}


def previous_campaign(out: Path, record: dict, ignore: tuple[str, ...] = ()) -> dict | None:
    """The campaign record in ``out`` if it is the campaign ``record`` describes (the keys ``ignore`` aside);
    None when ``out`` holds no runs; a named :class:`SimulationError` for another campaign or a damaged record."""
    csv_path, rec_path = out / "runs.csv", out / "campaign.json"
    if not os.path.lexists(csv_path):
        return None
    try:
        before = json.loads(read_regular(rec_path, RECORD_BYTES, str(rec_path), nofollow=True))
    except (OSError, OutputError, ValueError):
        raise SimulationError(f"cannot resume in {out}: it has runs.csv but no readable campaign.json") from None
    if not isinstance(before, dict) or not isinstance(before.get("campaign_id"), str):
        raise SimulationError(f"cannot resume in {out}: its campaign.json is not a campaign record of this stlgen "
                              f"(a JSON {type(before).__name__} without a campaign id); run without --resume, or use "
                              "another --out")
    changed = sorted(k for k in record if k not in ignore and before.get(k) != record[k])
    if changed:
        raise SimulationError(f"cannot resume in {out}: it holds another campaign (different "
                              + ", ".join(f"{k}: {before.get(k)!r} there, {record[k]!r} now" for k in changed) + ")")
    return before


def resumed_rows(out: Path, record: dict, columns: list[str], runs: int, base_seed: int
                 ) -> tuple[list[dict], str | None]:
    """The finished rows of the campaign in ``out`` (for ``resume``): same campaign, seeds as derived; and that
    campaign's id (None: nothing to resume)."""
    before = previous_campaign(out, record)
    if before is None:
        return [], None
    csv_path = out / "runs.csv"
    try:
        rows = read_rows(csv_path, columns)
    except (OSError, ValueError) as exc:
        raise SimulationError(f"cannot resume from {csv_path}: {exc}") from None
    done = {}
    for r in rows:
        if 0 <= r["run"] < runs and r["seed"] == run_seed(base_seed, r["run"]):
            done[r["run"]] = r
    return [done[k] for k in sorted(done)], before["campaign_id"]


def of_campaign(path: Path, campaign_id: str) -> bool:
    """Whether ``runs/run_<k>.json`` was written by this campaign (a file of an older campaign is never bound)."""
    try:
        data = json.loads(read_regular(path, RUN_RECORD_BYTES, str(path), nofollow=True))
    except (OSError, OutputError, ValueError):
        return False
    return isinstance(data, dict) and data.get("campaign_id") == campaign_id
