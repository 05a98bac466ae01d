"""Evaluate a stored policy and the baselines on held-out windows; write `evaluation_metrics` and a plot.

Windows start on held-out recordings (every `eval_stride` frames, with one past frame for the
constant-velocity baseline); for horizon h only windows with h future frames in the recording
count. Rows: one per (model, horizon) overall (source and actor null), per source, and per actor of
the primitive behind the window's prompt (`no_primitive` where the prompt is the task).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch

from openego_assets import warehouse
from openego_assets.atomic import atomic_write_text
from schemas.tables import EVALUATION_METRICS
from training.baselines import BASELINES, predict_baseline
from training.data import assign_split, dumps, gather, load_store
from training.metrics import per_window
from training.plots import plot_metrics, plot_trajectories
from training.train import encode_prompts, load_policy, models_dir, resolve_device

NO_PRIMITIVE = "no_primitive"  # actor group of windows prompted with the recording's task


@dataclass
class EvalResult:
    model_id: str
    rows: list[dict]
    plot_path: Path
    heldout_recordings: list[str]
    n_windows: int
    trajectory_plot_path: Path | None = None


def is_overall(row: dict) -> bool:
    """An overall row: neither a per-source nor a per-actor one."""
    return row.get("source") is None and row.get("actor") is None


def _metric_rows(
    model_id: str, horizon: int, pred, target, mask, sources: np.ndarray, actors: np.ndarray
) -> list[dict]:
    """Overall, per-source and per-actor rows; per-window values are computed once and averaged per group."""
    w = per_window(pred, target, mask)
    counted = ~np.isnan(w["aed"])
    rows = []
    groups: list[tuple[str | None, str | None, np.ndarray]] = [(None, None, np.ones(len(pred), bool))]
    groups += [(s, None, sources == s) for s in sorted(set(sources.tolist()))]
    groups += [(None, a, actors == a) for a in sorted(set(actors.tolist()))]
    for src, actor, sel in groups:

        def mean(name: str, sel=sel) -> float:
            v = w[name][sel]
            v = v[~np.isnan(v)]
            return float(v.mean()) if len(v) else math.nan

        rows.append(
            {
                "model_id": model_id,
                "horizon": int(horizon),
                "aed": mean("aed"),
                "fed": mean("fed"),
                "dtw": mean("dtw"),
                "n_windows": int(counted[sel].sum()),
                "source": src,
                "actor": actor,
            }
        )
    return rows


def predict(
    model, text_table: torch.Tensor, batch, device: torch.device, horizon: int, amp: bool = True
) -> np.ndarray:
    """(B, horizon, 42, 3) predictions. Beyond the model's own horizon the policy is rolled out in
    chunks: its predicted states become the next chunk's state history (same image and prompt)."""
    b = batch.to_torch(device)
    text = text_table[b["prompt_id"]]
    state, visible = b["state"], b["state_visible"]
    chunks = []
    done = 0
    with (
        torch.no_grad(),
        torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp and device.type == "cuda"),
    ):
        while done < horizon:
            out = model(b["image"], text, state, visible).float()
            chunks.append(out)
            done += out.shape[1]
            state = torch.cat([state, out], dim=1)[:, -state.shape[1] :]
            visible = torch.ones_like(visible)  # predicted states are complete
    return torch.cat(chunks, dim=1)[:, :horizon].cpu().numpy()


def evaluate(
    data_dir: str | Path,
    model_id: str | None = None,
    *,
    horizons: list[int] | None = None,
    device: str = "cpu",
    stride: int | None = None,
    write: bool = True,
) -> EvalResult:
    """Metrics of the policy `model_id` (default: the latest) and both baselines on held-out data."""
    dev = resolve_device(device)
    model, cfg, snap = load_policy(data_dir, model_id, device=str(dev))
    model_id = model_id or Path(models_dir(data_dir) / "LATEST").read_text().strip()
    cfg = cfg.model_copy(update={"data_dir": str(data_dir)})
    if cfg.num_threads and dev.type == "cpu":
        torch.set_num_threads(cfg.num_threads)
    horizons = sorted(horizons or cfg.eval_horizons)
    store = load_store(
        data_dir,
        fps=cfg.fps,
        max_gap_s=cfg.max_gap_s,
        image_size=cfg.image_size,
        sources=cfg.sources,
        use_video=cfg.image_input,
        prompt_lookahead_s=cfg.prompt_lookahead_s,
    )
    split = assign_split(store, data_dir)
    trained_on = set(snap["train_recordings"])
    heldout = [store.recording_ids[i] for i in split.heldout]
    leaked = sorted(trained_on.intersection(heldout))
    if leaked:
        raise ValueError(
            f"{data_dir}: recordings {leaked[:5]} are held out now but model {model_id} trained on them"
        )
    if not heldout:
        raise ValueError(f"{data_dir}: no held-out recordings to evaluate on")
    store.set_fill(model.state_mean.reshape(-1, 3).cpu().numpy())  # the training side's fill
    text_table = torch.from_numpy(encode_prompts(cfg, store.prompts)).to(dev)
    starts = store.window_starts(
        split.heldout, min_future=min(horizons), min_past=1, stride=stride or cfg.eval_stride
    )
    if len(starts) == 0:
        raise ValueError(f"{data_dir}: held-out recordings are too short for horizon {min(horizons)}")
    rec = store.frame_rec[starts]
    remaining = store.rec_start[rec] + store.rec_len[rec] - 1 - starts
    max_h = max(horizons)
    prompt_ids = store.prompt_id[starts].astype(np.int64)
    if cfg.ablation == "shuffled-text":  # each window gets another window's prompt (seeded)
        prompt_ids = prompt_ids[np.random.default_rng(cfg.seed).permutation(len(starts))]
    preds, targets, masks, currents, previous = [], [], [], [], []
    for a in range(0, len(starts), cfg.eval_batch_size):
        batch = gather(store, starts[a : a + cfg.eval_batch_size], max_h, cfg.state_history)
        batch.prompt_id = prompt_ids[a : a + cfg.eval_batch_size]
        preds.append(predict(model, text_table, batch, dev, max_h, cfg.amp))
        targets.append(batch.target)
        masks.append(batch.target_mask)
        currents.append(batch.base)
        previous.append(batch.previous)
    pred, target, mask = np.concatenate(preds), np.concatenate(targets), np.concatenate(masks)
    cur, prev = np.concatenate(currents), np.concatenate(previous)
    sources = np.asarray([store.sources[r] for r in rec], dtype=object)
    frame_actor = store.frame_actor if store.frame_actor is not None else np.full(store.num_frames, None)
    actors = np.asarray([a or NO_PRIMITIVE for a in frame_actor[starts]], dtype=object)
    rows: list[dict] = []
    for name, p_all in [(model_id, pred)] + [(b, predict_baseline(b, cur, prev, max_h)) for b in BASELINES]:
        for h in horizons:
            sel = remaining >= h
            if sel.any():
                rows += _metric_rows(
                    name, h, p_all[sel, :h], target[sel, :h], mask[sel, :h], sources[sel], actors[sel]
                )
    out_dir = models_dir(data_dir) / model_id
    plot_path = plot_metrics(
        rows, out_dir / "metrics.png", title=f"{model_id} on {len(heldout)} held-out recordings"
    )
    shown = trajectory_windows(target, mask, cur)
    trajectory_path = plot_trajectories(
        pred[shown],
        target[shown],
        mask[shown],
        [
            f"{store.recording_ids[rec[i]]} t={store.t_s[starts[i]] - store.t_s[store.rec_start[rec[i]]]:.1f}s"
            for i in shown
        ],
        out_dir / "trajectories.png",
        title=f"{model_id}: predicted (dashed) vs true (solid), {max_h} frames",
    )
    window_recordings = sorted({store.recording_ids[r] for r in np.unique(rec)})
    report = {
        "model_id": model_id,
        "rows": rows,
        "heldout_recordings": heldout,
        "window_recordings": window_recordings,
        "n_windows": int(len(starts)),
        "split_hash": split.hash,
        "trained_split_hash": snap.get("split_hash"),
    }
    atomic_write_text(out_dir / "evaluation.json", dumps(report))
    if write:
        write_metrics(data_dir, rows)
    return EvalResult(model_id, rows, plot_path, heldout, int(len(starts)), trajectory_path)


def trajectory_windows(
    target: np.ndarray, mask: np.ndarray, current: np.ndarray, count: int = 4
) -> np.ndarray:
    """Indices of `count` held-out windows to plot: among windows whose wrists stay visible, the ones
    that move most, at most one per eighth of the list (so not all from one recording)."""
    wrists = [0, 21]
    seen = mask[:, :, wrists].all(axis=(1, 2))
    motion = np.where(seen, np.linalg.norm(target[:, -1, wrists] - current[:, wrists], axis=-1).max(-1), -1.0)
    bins = np.array_split(np.arange(len(target)), max(1, min(8, len(target))))
    best = [b[np.argmax(motion[b])] for b in bins if len(b)]
    best = sorted(best, key=lambda i: -motion[i])[:count]
    return np.asarray(sorted(best), np.int64)


def write_metrics(data_dir: str | Path, rows: list[dict]) -> int:
    """Replace the rows of these models in `evaluation_metrics`, keep every other model's rows."""
    new_models = {r["model_id"] for r in rows}
    old = [
        r
        for r in warehouse.read_table(data_dir, "evaluation_metrics").to_pylist()
        if r["model_id"] not in new_models
    ]
    table = pa.Table.from_pylist(old + rows, schema=EVALUATION_METRICS)
    return warehouse.write_partition(data_dir, "evaluation_metrics", None, table)


def load_evaluation(data_dir: str | Path, model_id: str) -> dict:
    return json.loads((models_dir(data_dir) / model_id / "evaluation.json").read_text())


METRICS_HEADER = ("model", "horizon", "AED (m)", "FED (m)", "DTW (m)", "windows")


def metrics_table(rows: list[dict]) -> list[tuple[str, ...]]:
    """The overall rows (source null) as formatted cells, by (horizon, model): one table for every view
    (the CLI's text, the Dagster asset's markdown, the demo's rich table). Columns: METRICS_HEADER."""
    overall = sorted((r for r in rows if is_overall(r)), key=lambda r: (r["horizon"], r["model_id"]))
    return [
        (
            r["model_id"],
            str(r["horizon"]),
            f"{r['aed']:.4f}",
            f"{r['fed']:.4f}",
            f"{r['dtw']:.4f}",
            str(r["n_windows"]),
        )
        for r in overall
    ]


def format_groups(rows: list[dict], horizon: int) -> str:
    """AED at `horizon` per source and per actor (rows) and model (columns), as a markdown table."""
    at = [r for r in rows if r["horizon"] == horizon and not is_overall(r)]
    models = sorted({r["model_id"] for r in at})
    groups = sorted({("source", r["source"]) if r["source"] else ("actor", r["actor"]) for r in at})
    aed = {(("source", r["source"]) if r["source"] else ("actor", r["actor"]), r["model_id"]): r for r in at}
    lines = ["| group | windows | " + " | ".join(models) + " |", "|---|---|" + "---|" * len(models)]
    for g in groups:
        n = max((aed[(g, m)]["n_windows"] for m in models if (g, m) in aed), default=0)
        cells = [f"{aed[(g, m)]['aed']:.4f}" if (g, m) in aed else "" for m in models]
        lines.append(f"| {g[0]} {g[1]} | {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_table(rows: list[dict], *, markdown: bool = False) -> str:
    """`metrics_table` as fixed-width text, or as a markdown table."""
    cells = metrics_table(rows)
    if markdown:
        lines = ["| " + " | ".join(METRICS_HEADER) + " |", "|" + "---|" * len(METRICS_HEADER)]
        return "\n".join(lines + ["| " + " | ".join(c) + " |" for c in cells])
    widths = [max(len(x) for x in col) for col in zip(METRICS_HEADER, *cells, strict=False)]

    def line(cells: tuple[str, ...]) -> str:
        return "  ".join(
            x.ljust(w) if k == 0 else x.rjust(w) for k, (x, w) in enumerate(zip(cells, widths, strict=True))
        )

    return "\n".join(line(c) for c in [METRICS_HEADER, *cells])
