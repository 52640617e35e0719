"""Comparing runs: position (and heading) error of each run, aligned in time, RMS and reduction.

Column convention of a run's samples (what the server's rigs record, and what an experiment should
record for its runs to be comparable): ``t_s`` (time, s), the measured position ``x_m``, ``y_m``
(``z_m``) and the target ``target_x_m``, ``target_y_m`` (``target_z_m``); optionally
``heading_rad`` and ``target_heading_rad``. A run may instead carry its error directly as
``error_m``.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def position_error(columns: list[str], data: np.ndarray) -> np.ndarray:
    """Euclidean position error per sample, shape (n,), m; ValueError if the run has no
    position/target columns."""
    if "error_m" in columns:
        return data[:, columns.index("error_m")]
    axes = [a for a in ("x", "y", "z") if f"{a}_m" in columns and f"target_{a}_m" in columns]
    if not axes:
        raise ValueError(
            "run has neither an error_m column nor matching <axis>_m / target_<axis>_m columns"
        )
    diff = np.stack(
        [data[:, columns.index(f"{a}_m")] - data[:, columns.index(f"target_{a}_m")] for a in axes],
        axis=-1,
    )
    return np.linalg.norm(diff, axis=-1)


def heading_error(columns: list[str], data: np.ndarray) -> np.ndarray | None:
    """Wrapped heading error per sample, shape (n,), rad in (−π, π]; None without headings."""
    if "heading_rad" not in columns or "target_heading_rad" not in columns:
        return None
    d = data[:, columns.index("heading_rad")] - data[:, columns.index("target_heading_rad")]
    return np.angle(np.exp(1j * d))


def _stats_mm(err_m: np.ndarray) -> dict[str, float | None]:
    e = err_m[np.isfinite(err_m)]
    if e.size == 0:
        return {"rms_mm": None, "mean_mm": None, "std_mm": None, "max_mm": None}
    return {
        "rms_mm": float(np.sqrt(np.mean(e**2)) * 1e3),
        "mean_mm": float(e.mean() * 1e3),
        "std_mm": float(e.std() * 1e3),
        "max_mm": float(e.max() * 1e3),
    }


def compare_runs(
    runs: list[tuple[dict[str, Any], list[str], np.ndarray]], points: int = 500
) -> dict[str, Any]:
    """Compare runs given as (metadata, columns, samples).

    Each run's error is taken against time since its own first sample and resampled onto a common
    grid over the time all runs share (``points`` samples), so curves can be overlaid. The
    reduction of each run is against the first one: 100·(RMS_first − RMS_run)/RMS_first, %.
    """
    if len(runs) < 2:
        raise ValueError("compare needs at least two runs")
    rows = []
    series = []
    for meta, columns, data in runs:
        if data.shape[0] < 2:
            raise ValueError(f"run {meta['id']} has fewer than two samples")
        if "t_s" not in columns:
            raise ValueError(f"run {meta['id']} has no t_s column")
        t = data[:, columns.index("t_s")]
        err = position_error(columns, data)
        head = heading_error(columns, data)
        row = {
            "id": meta["id"],
            "rig": meta["rig"],
            "model": meta["model"],
            "path": meta["path"],
            "outcome": meta["outcome"],
            "n_samples": int(data.shape[0]),
            "duration_s": float(t[-1] - t[0]),
            **_stats_mm(err),
            "rms_heading_deg": None,
        }
        if head is not None and np.isfinite(head).any():
            h = head[np.isfinite(head)]
            row["rms_heading_deg"] = float(np.degrees(np.sqrt(np.mean(h**2))))
        rows.append(row)
        series.append((t - t[0], err))
    overlap = min(float(t[-1]) for t, _ in series)
    grid = np.linspace(0.0, overlap, max(2, int(points)))
    aligned = {}
    for row, (t, err) in zip(rows, series, strict=True):
        ok = np.isfinite(err)
        aligned[str(row["id"])] = (np.interp(grid, t[ok], err[ok]) * 1e3).tolist()
    ref = rows[0]["rms_mm"]
    reduction = {}
    for row in rows:
        rms = row["rms_mm"]
        reduction[str(row["id"])] = (
            None if ref in (None, 0.0) or rms is None else 100.0 * (ref - rms) / ref
        )
    return {
        "reference_id": rows[0]["id"],
        "runs": rows,
        "aligned": {"t_s": grid.tolist(), "error_mm": aligned},
        "reduction_pct": reduction,
    }
