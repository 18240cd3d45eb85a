# SPDX-License-Identifier: GPL-3.0-or-later
"""The evaluation table as text, JSON and Markdown, and the beat plot of one held-out clip."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

COLUMNS = (  # key, header, format
    ("maje_mm", "MAJE (mm)", "{:.2f}"),
    ("mad_mm", "MAD (mm/f^2)", "{:.3f}"),
    ("fgd", "FGD", "{:.4g}"),
    ("beat_consistency", "Beat cons.", "{:.3f}"),
    ("style_diversity_mm", "Style div. (mm)", "{:.2f}"),
)


def _cell(value, fmt: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return fmt.format(value)


def table_rows(rows: list[dict]) -> list[list[str]]:
    return [[r["name"]] + [_cell(r.get(k), f) for k, _, f in COLUMNS] for r in rows]


def text_table(rows: list[dict]) -> str:
    header = ["model"] + [h for _, h, _ in COLUMNS]
    body = table_rows(rows)
    widths = [max(len(line[i]) for line in [header] + body) for i in range(len(header))]
    fmt = lambda line: "  ".join(  # noqa: E731 - a one-line formatter
        c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(line, widths)))
    return "\n".join([fmt(header), "  ".join("-" * w for w in widths)] + [fmt(b) for b in body])


def markdown_table(rows: list[dict]) -> str:
    header = ["model"] + [h for _, h, _ in COLUMNS]
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join(["---"] + ["---:"] * len(COLUMNS)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in table_rows(rows)]
    return "\n".join(lines)


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return None if math.isnan(float(value)) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    return value


def write_reports(out_dir, rows: list[dict], details: dict, notes: list[str]) -> dict:
    """metrics.json and metrics.md under out_dir; returns their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path = out_dir / "metrics.json"
    json_path.write_text(json.dumps(_jsonable({"rows": rows, **details}), indent=1,
                                    allow_nan=False), encoding="utf-8")
    md = ["# Held-out evaluation", "", markdown_table(rows), ""]
    curve = details.get("diversity_vs_variation")
    if curve:
        md += ["Style diversity (mm) against the variation control:", "",
               "| model | " + " | ".join(f"variation {v}" for v in curve["variation"]) + " |",
               "|---|" + "---:|" * len(curve["variation"])]
        md += [f"| {name} | " + " | ".join(f"{d:.2f}" for d in values) + " |"
               for name, values in curve["models"].items()]
        md.append("")
    md += [f"- {n}" for n in notes]
    md_path = out_dir / "metrics.md"
    md_path.write_text("\n".join(md) + "\n", encoding="utf-8")
    return {"json": json_path, "markdown": md_path}


def beat_plot(path, fps: float, gt_speed: np.ndarray, model_speed: np.ndarray,
              onset_env: np.ndarray, env_times: np.ndarray, onsets: np.ndarray,
              title: str, model_name: str = "model") -> Path:
    """Wrist speed of ground truth and model against the speech's onset strength (PNG)."""
    import matplotlib

    matplotlib.use("Agg")  # files only; never a window
    from matplotlib import pyplot as plt

    t = (np.arange(len(gt_speed)) + 0.5) / fps
    fig, ax = plt.subplots(figsize=(12, 4), dpi=110)
    ax.plot(t, gt_speed, color="black", lw=1.4, label="ground truth wrist speed")
    ax.plot(t, model_speed, color="tab:orange", lw=1.4, label=f"{model_name} wrist speed")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("mean wrist speed (m/s)")
    env_ax = ax.twinx()
    peak = float(np.max(onset_env)) if len(onset_env) else 1.0
    env_ax.fill_between(env_times, onset_env / (peak or 1.0), color="tab:blue", alpha=0.2,
                        label="speech onset strength")
    env_ax.vlines(onsets, 0, 1, color="tab:blue", lw=0.6, alpha=0.6, label="speech onsets")
    env_ax.set_ylim(0, 1.05)
    env_ax.set_ylabel("onset strength (normalised)")
    handles = ax.get_legend_handles_labels()
    extra = env_ax.get_legend_handles_labels()
    ax.legend(handles[0] + extra[0], handles[1] + extra[1], loc="upper right", fontsize=8)
    ax.set_title(title)
    ax.set_xlim(0, max(t[-1] if len(t) else 0, env_times[-1] if len(env_times) else 0))
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
