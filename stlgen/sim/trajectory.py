"""A run's trajectory as a file: the named arrays of a SimulationResult in an npz (keys from stlgen.names.npz_key),
written atomically, and read back with its checks."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from stlgen.errors import ResultMismatchError, SimulationError
from stlgen.files.result_set import ResultSet, load_results
from stlgen.names import npz_key
from stlgen.sim.result import SimulationResult

#: trajectory.npz: each kind of array and how many agent ids its key carries (``xhat_<i>_<r>``: 2)
TRAJECTORY_KINDS = {"t": 0, "run_id": 0, "x": 1, "u": 1, "w": 1, "xhat": 2, "delta": 2, "estimation_error": 2,
                    "observer_normalized_error": 2, "e": 1, "robustness_estimated": 1, "robustness_true": 1,
                    "tightened_funnel": 1}


def trajectory_arrays(result: SimulationResult) -> dict[str, np.ndarray]:
    """The arrays of ``trajectory.npz``, keyed by :func:`stlgen.names.npz_key` (ids of letters and digits as they
    are: ``x_1``, ``xhat_2_4``; any other id reversibly escaped, so no two arrays share a key).

    ``estimation_error_<i>_<r>`` is x_tilde_r^i = x_hat_r^i - x_r; ``observer_normalized_error_<i>_<r>`` is the
    observer's normalized consensus error xi_r^i / rho_r^i (Section 2.5, the quantity its funnel bounds by 1;
    called ``observer_error_<i>_<r>`` before)."""
    arrays = {"t": result.t}
    for kind, group in (("x", result.x), ("u", result.u), ("w", result.w)):
        for a, v in group.items():
            arrays[npz_key(kind, a)] = v
    for (i, r), v in result.xhat.items():
        arrays[npz_key("xhat", i, r)] = v
        arrays[npz_key("delta", i, r)] = result.delta[(i, r)]
        arrays[npz_key("estimation_error", i, r)] = v - result.x[r]
        arrays[npz_key("observer_normalized_error", i, r)] = result.observer_error[(i, r)]
    for a, v in result.e.items():
        arrays[npz_key("e", a)] = v
        arrays[npz_key("robustness_estimated", a)] = result.robustness_estimated[a]
        if a in result.robustness_true:
            arrays[npz_key("robustness_true", a)] = result.robustness_true[a]
        arrays[npz_key("tightened_funnel", a)] = result.tightened_funnel[a]
    for k, v in result.extra.items():
        if k in arrays:
            raise SimulationError(f"extra array {k!r} would replace a trajectory array of the same key")
        arrays[k] = v
    for k, v in arrays.items():
        if not np.all(np.isfinite(v)):
            raise SimulationError(f"array {k} has non-finite values; refusing to save it")
    return arrays


def save(result: SimulationResult, out_dir, report: dict | None = None, *, results=None) -> tuple[Path, Path]:
    """Write ``trajectory.npz`` and then ``report.json`` into ``out_dir``, each atomically; the report carries the
    run id (also stored in the npz as ``run_id``, its 16 bytes as uint8) and the SHA-256 of every file of the run, so
    :func:`load_trajectory` never pairs a trajectory with the report of another run. ``results``: the
    :class:`stlgen.files.result_set.ResultSet` of a larger run (``demo``) whose other files the report also binds."""
    rs = results if results is not None else ResultSet(out_dir, "simulate")
    arrays = trajectory_arrays(result)
    arrays["run_id"] = np.frombuffer(bytes.fromhex(rs.run_id), dtype=np.uint8)  # 16 bytes, numeric like the rest
    payload: dict[str, Any] = arrays  # numpy's stubs would read a ``**`` of arrays as allow_pickle
    traj = rs.write("trajectory.npz", lambda fh: np.savez_compressed(fh, **payload))
    rep = rs.commit("report.json", report if report is not None else result.report(), default=_json)
    return traj, rep


def load_trajectory(out_dir) -> tuple[dict[str, np.ndarray], dict]:
    """``(arrays, report)`` of a result folder, after checking that ``trajectory.npz`` is the one the report
    records (:class:`~stlgen.errors.ResultMismatchError` otherwise)."""
    report = load_results(out_dir, "report.json")
    with np.load(Path(out_dir) / "trajectory.npz", allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    stored = bytes(arrays["run_id"].astype(np.uint8)).hex() if "run_id" in arrays else None
    if stored != report["run_id"]:
        raise ResultMismatchError(f"{Path(out_dir) / 'trajectory.npz'} carries run id {stored}, "
                                  f"the report {report['run_id']}")
    return arrays, report


def _json(obj):
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(type(obj))
