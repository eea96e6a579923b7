"""The benchmark report (:func:`czo.evaluation.benchmark.run_benchmark`) as files.

:func:`write_report` writes ``results.json`` (the report, with the metrics pooled over
collections under ``overall``), ``results.md`` (:func:`format_table`, a table like the
paper's Table 1) and cumulative error curves (``curves_<collection>.png``,
``curves_all.png``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from czo.evaluation.metrics import cumulative_curve
from czo.evaluation.quality import quality_table
from czo.io.atomic import atomic_write_text

__all__ = ["format_table", "write_report"]


def _overall(report: dict) -> dict:
    """Per method: metrics pooled over collections (errors weighted by points)."""
    pooled: dict[str, dict] = {}
    for c in report["collections"].values():
        for m, s in c["methods"].items():
            p = pooled.setdefault(
                m,
                {
                    "error": [],
                    "symmetric_error": [],
                    "bijectivity": [],
                    "cycle": [],
                    "total": 0.0,
                    "edges": 0,
                },
            )
            for key in ("error", "symmetric_error", "bijectivity", "cycle"):
                if s[key] is not None:
                    p[key].append((s[key], c["n_pairs"]))
            p["total"] += s["seconds"].get("total", 0.0)
            p["edges"] += c["n_edges"]
    out = {}
    for m, p in pooled.items():
        row = {}
        for key in ("error", "symmetric_error", "bijectivity", "cycle"):
            vals = p[key]
            row[key] = (
                float(sum(v * w for v, w in vals) / sum(w for _, w in vals)) if vals else None
            )
        row["seconds"] = p["total"]
        row["seconds_per_edge"] = p["total"] / max(p["edges"], 1)
        out[m] = row
    return out


def format_table(report: dict) -> str:
    """Markdown table: one row per method, pooled over collections, then per collection."""

    def cell(v, scale=1e3):
        return "–" if v is None else f"{v * scale:.1f}"

    params = report["params"]
    subset = params.get("max_eval_vertices")
    on = f" on {subset} seeded vertices per shape" if subset else ""
    drawn = params.get("subset")
    lines = [
        f"# {report['dataset']}: init `{report['init']}`"
        + (f" (hypotheses {','.join(report['hypotheses'])})" if report.get("hypotheses") else ""),
        "",
        *(
            [f"{drawn[0]} shapes per collection drawn with seed {drawn[1]}, all their pairs.", ""]
            if drawn
            else []
        ),
        f"k {params['k_init']} → {params['k_final']} step {params['step']}, "
        f"{params['n_samples']} samples; errors × 10⁻³ (geodesic / √area; bijectivity and "
        f"cycles Euclidean / √area{on}); {report['versions']['cores']} cores.",
        "",
        "| method | error | sym. error | bijectivity | 3-cycle | runtime (s) | s / edge |",
        "|---|---|---|---|---|---|---|",
    ]
    for m, r in _overall(report).items():
        lines.append(
            f"| {m} | {cell(r['error'])} | {cell(r['symmetric_error'])} | "
            f"{cell(r['bijectivity'])} | {cell(r['cycle'])} | "
            + ("–" if m == "initial" else f"{r['seconds']:.1f}")
            + " | "
            + ("–" if m == "initial" else f"{r['seconds_per_edge']:.3f}")
            + " |"
        )
    lines += ["", "Per collection: error / bijectivity / 3-cycle (× 10⁻³):", ""]
    colls = report["collections"]
    methods = list(dict.fromkeys(m for data in colls.values() for m in data["methods"]))
    lines.append("| collection | shapes | edges | pairs | " + " | ".join(methods) + " |")
    lines.append("|---" * (4 + len(methods)) + "|")
    failures, choices = [], []
    for c, data in colls.items():
        vals = [
            " / ".join(cell(data["methods"][m][key]) for key in ("error", "bijectivity", "cycle"))
            if m in data["methods"]
            else "failed"
            for m in methods
        ]
        lines.append(
            f"| {c} | {data['n_shapes']} | {data['n_edges']} | {data['n_pairs']} | "
            + " | ".join(vals)
            + " |"
        )
        failures += [f"- {c}: {m} failed: {msg}" for m, msg in data.get("failed", {}).items()]
        choices += [
            f"- {c}: {m} chose {ch['method']} (spectral dispersion {ch['dispersion']:.3f}, "
            f"threshold {ch['threshold']:g})"
            for m, ch in data.get("method_choices", {}).items()
        ]
    if choices:
        lines += ["", *choices]
    if failures:
        lines += ["", *failures]
    return "\n".join(lines + quality_table(report)) + "\n"


def write_report(report: dict, out_dir: str | Path) -> list[Path]:
    """Write ``results.json``, ``results.md`` and curve PNGs into ``out_dir``."""
    from czo.viz.plot import plot_error_curves

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    pooled: dict[str, list[np.ndarray]] = {}
    for c, data in report["collections"].items():
        errs = data["_errors"]
        curves, means = {}, {}
        for m, e in errs.items():
            if e:
                arr = np.concatenate([np.ravel(x) for x in e])
                pooled.setdefault(m, []).append(arr)
                curves[m] = cumulative_curve(arr)
                means[m] = float(arr.mean())
        if curves:
            written.append(
                plot_error_curves(
                    curves,
                    out / f"curves_{c}.png",
                    title=f"{report['dataset']} / {c}",
                    mean_errors=means,
                )
            )
    if len(report["collections"]) > 1 and pooled:
        curves = {m: cumulative_curve(np.concatenate(v)) for m, v in pooled.items()}
        means = {m: float(np.concatenate(v).mean()) for m, v in pooled.items()}
        written.append(
            plot_error_curves(
                curves, out / "curves_all.png", title=report["dataset"], mean_errors=means
            )
        )
    clean = {
        **report,
        "overall": _overall(report),
        "collections": {
            c: {k: v for k, v in d.items() if not k.startswith("_")}
            for c, d in report["collections"].items()
        },
    }
    atomic_write_text(out / "results.json", json.dumps(clean, indent=2))
    atomic_write_text(out / "results.md", format_table(report))
    return [out / "results.json", out / "results.md", *written]
