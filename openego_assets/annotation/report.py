"""Summaries of `primitive_scores` (read through the DuckDB catalog): the distributions, the share
passing each check, and the worst examples; shared by the asset checks and `openego report`."""

from __future__ import annotations

from typing import Any

import duckdb
import numpy as np

# Per-source check thresholds on the share of scored primitives that pass (docs/primitives.md).
MIN_ACTOR_OK_SHARE = 0.8  # of the primitives whose actor could be judged
# Exact sample primitives pass the boundary test 98-99% of the time (scoring:v2, bench/primitives.py);
# the small test warehouses of the sources with their own annotations score from 0.43, and real sources drift more (the
# paper's "temporal drift"): the warning is for a source whose spans are mostly off.
MIN_BOUNDARIES_OK_SHARE = 0.3
MIN_MEAN_COVERAGE = 0.5
HIST_BINS = {
    "actor_agreement": (0.0, 1.0),
    "onset_drift_s": (-3.0, 3.0),
    "end_drift_s": (-3.0, 3.0),
    "coverage": (0.0, 1.0),
}


def _hist(values: np.ndarray, lo: float, hi: float, bins: int = 6) -> list[tuple[str, int]]:
    edges = np.linspace(lo, hi, bins + 1)
    counts, _ = np.histogram(np.clip(values, lo, hi), bins=edges)
    return [(f"[{a:.2g}, {b:.2g})", int(c)) for a, b, c in zip(edges[:-1], edges[1:], counts, strict=True)]


def summarize(con: duckdb.DuckDBPyConnection, source: str | None = None, worst: int = 5) -> dict[str, Any]:
    """Counts, pass shares, histograms and the `worst` primitives per source (all sources if None)."""
    where, params = ("WHERE s.source = ?", [source]) if source else ("", [])
    rows = con.execute(
        f"""SELECT s.source, s.primitive_id, s.origin, s.actor, s.actor_agreement, s.onset_drift_s,
                   s.end_drift_s, s.coverage, s.actor_ok, s.boundaries_ok, s.refined, p.label
            FROM primitive_scores s LEFT JOIN primitives p USING (primitive_id) {where}
            ORDER BY s.source, s.primitive_id""",
        params,
    ).fetchall()
    out: dict[str, Any] = {}
    for src in sorted({r[0] for r in rows}):
        rs = [r for r in rows if r[0] == src]
        col = {k: np.array([np.nan if r[i] is None else r[i] for r in rs], float) for i, k in enumerate(
            ("actor_agreement", "onset_drift_s", "end_drift_s", "coverage"), start=4)}  # fmt: skip
        judged_actor = [r[8] for r in rs if r[8] is not None]
        judged_bounds = [r[9] for r in rs if r[9] is not None]
        bad = sorted(
            rs, key=lambda r: ((r[8] is not False) + (r[9] is not False), r[4] if r[4] is not None else 1.0)
        )[:worst]
        out[src] = {
            "primitives": len(rs),
            "by_origin": {o: sum(r[2] == o for r in rs) for o in sorted({r[2] for r in rs})},
            "actor_ok_share": float(np.mean(judged_actor)) if judged_actor else None,
            "boundaries_ok_share": float(np.mean(judged_bounds)) if judged_bounds else None,
            "mean_coverage": float(np.nanmean(col["coverage"])) if rs else None,
            "refined": int(sum(bool(r[10]) for r in rs)),
            "histograms": {
                k: _hist(v[np.isfinite(v)], *HIST_BINS[k]) for k, v in col.items() if np.isfinite(v).any()
            },
            "worst": [
                {
                    "primitive_id": r[1],
                    "actor": r[3],
                    "actor_agreement": r[4],
                    "onset_drift_s": r[5],
                    "end_drift_s": r[6],
                    "coverage": r[7],
                    "label": r[11],
                }
                for r in bad
                if r[8] is False or r[9] is False
            ],  # fmt: skip
        }
    return out


def failures(summary: dict[str, Any]) -> list[str]:
    """The thresholds one source's summary misses (empty: the check passes)."""
    bad = []
    if summary["actor_ok_share"] is not None and summary["actor_ok_share"] < MIN_ACTOR_OK_SHARE:
        bad.append(f"actor_ok share {summary['actor_ok_share']:.2f} < {MIN_ACTOR_OK_SHARE}")
    if (
        summary["boundaries_ok_share"] is not None
        and summary["boundaries_ok_share"] < MIN_BOUNDARIES_OK_SHARE
    ):
        bad.append(f"boundaries_ok share {summary['boundaries_ok_share']:.2f} < {MIN_BOUNDARIES_OK_SHARE}")
    if summary["mean_coverage"] is not None and summary["mean_coverage"] < MIN_MEAN_COVERAGE:
        bad.append(f"mean coverage {summary['mean_coverage']:.2f} < {MIN_MEAN_COVERAGE}")
    return bad


def _share(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.2f}"


def markdown(source: str, s: dict[str, Any]) -> str:
    """One source's summary as markdown: shares, histograms, worst examples."""
    lines = [
        f"### {source}: {s['primitives']} primitives ({', '.join(f'{k} {v}' for k, v in s['by_origin'].items())})",
        f"actor_ok {_share(s['actor_ok_share'])}, boundaries_ok {_share(s['boundaries_ok_share'])}, "
        f"mean coverage {_share(s['mean_coverage'])}, refined {s['refined']}",
        "",
    ]
    for k, hist in s["histograms"].items():
        lines += [f"| {k} | count |", "|---|---|"] + [f"| {b} | {c} |" for b, c in hist] + [""]
    if s["worst"]:
        lines += [
            "| worst primitive | actor | agreement | onset drift s | end drift s | label |",
            "|---|---|---|---|---|---|",
        ]
        for w in s["worst"]:
            lines.append(
                f"| {w['primitive_id']} | {w['actor']} | {w['actor_agreement']} | {w['onset_drift_s']} | "
                f"{w['end_drift_s']} | {w['label']} |"
            )
    return "\n".join(lines)
