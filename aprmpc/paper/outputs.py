"""The reproduction's files: tables (CSV, markdown), results.json, settings.json, REPORT.md,
and the figures and generated blocks copied into the documentation."""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..records.atomic import write_bytes, write_text
from .render import fill_markers, render_blocks, render_csv, render_table, report_markdown
from .tables import build_tables
from .verdicts import build_verdicts

__all__ = ["check_finite", "update_docs", "write_outputs"]


def check_finite(obj, where="results") -> None:
    """Raise ValueError at the first NaN or infinite number in ``obj`` (results.json is
    strict JSON)."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            check_finite(v, f"{where}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            check_finite(v, f"{where}[{i}]")
    elif isinstance(obj, float) and not math.isfinite(obj):
        raise ValueError(f"non-finite number at {where}")


def write_outputs(results: dict, out: Path) -> None:
    """Tables (CSV + markdown), results.json, settings.json and REPORT.md from ``results``."""
    tables = build_tables(results)
    results["tables"] = tables
    results["verdicts"] = build_verdicts(tables)
    for name, t in tables.items():
        write_text(out / f"{name}.csv", render_csv(t))
        write_text(out / f"{name}.md", render_table(t) + "\n")
    check_finite(results)
    write_text(out / "results.json", json.dumps(results, indent=1, allow_nan=False) + "\n")
    write_text(out / "settings.json", json.dumps(results["settings"], indent=2) + "\n")
    write_text(out / "REPORT.md", report_markdown(results))


def update_docs(results: dict, out: Path, docs: Path) -> None:
    """Copy the PNGs to ``docs/figures`` and fill the generated blocks of
    ``docs/REPRODUCTION.md`` (the prose around them is kept)."""
    doc_file, fig_dir = docs / "REPRODUCTION.md", docs / "figures"
    if not doc_file.is_file():
        raise FileNotFoundError(f"{doc_file} not found: it holds the prose around the blocks")
    for fig in results["figures"].values():
        write_bytes(fig_dir / fig["file"], (out / fig["file"]).read_bytes())
    text = fill_markers(doc_file.read_text(), render_blocks(results))
    write_text(doc_file, text)
    print(f"updated {doc_file} and {fig_dir}/", flush=True)
