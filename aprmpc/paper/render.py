"""The reproduction's markdown and CSV: tables, verdicts, settings, the run block, the
generated blocks of docs/REPRODUCTION.md and the report."""

from __future__ import annotations

import csv
import io
import re

from . import experiments as paper
from .tables import build_tables
from .verdicts import build_verdicts

__all__ = ["BLOCKS", "extract_block", "fill_markers", "fmt", "render_blocks", "render_csv",
           "render_run", "render_settings", "render_table", "render_verdicts",
           "report_markdown"]

BLOCKS = ("run", "settings", "table2", "table2_disturbed", "sec53", "table3",
          "table3_extended", "sensitivity", "verdicts")
_BEGIN = "<!-- BEGIN GENERATED: {} -->"
_END = "<!-- END GENERATED: {} -->"


def fmt(x, spec: str = ".2e") -> str:
    """A table cell: numbers in ``spec``, None as a dash, bools as yes/no."""
    if x is None:
        return "—"
    if isinstance(x, str):
        return x
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    return format(float(x), spec)


def _md(text) -> str:
    """Text for a markdown table cell (pipes escaped)."""
    return str(text).replace("|", "\\|")


def render_table(t: dict) -> str:
    """A table as GitHub markdown (title, header, rows, note)."""
    lines = [f"**{t['title']}**", "", "| " + " | ".join(_md(x) for x in t["labels"]) + " |",
             "|" + "|".join("---" for _ in t["labels"]) + "|"]
    for row in t["rows"]:
        cells = []
        for key, v in zip(t["columns"], row, strict=True):
            if key in ("lambda", "mass_factor", "disturbance_scale"):
                cells.append(fmt(v, "g"))
            elif key.startswith("ratio"):
                cells.append(fmt(v, ".3g"))
            elif key in ("step_time_median_us",):
                cells.append(fmt(v, ".0f"))
            else:
                cells.append(fmt(v))
        lines.append("| " + " | ".join(_md(c) for c in cells) + " |")
    lines += ["", f"*{t['note']}*"]
    return "\n".join(lines)


def render_csv(t: dict) -> str:
    """A table as CSV (floats as repr, so they read back exactly)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(t["columns"])
    for row in t["rows"]:
        w.writerow(["" if v is None else (repr(v) if isinstance(v, float) else v) for v in row])
    return buf.getvalue()


def render_verdicts(verdicts: list[dict]) -> str:
    """The verdicts as a markdown table."""
    lines = ["| claim | measured by | paper | holds in our runs | our numbers |",
             "|---|---|---|---|---|"]
    for v in verdicts:
        lines.append(f"| {_md(v['claim'])} | {_md(v['metric'])} | {v['paper']} | "
                     f"**{'yes' if v['holds'] else 'no'}** | {_md(v['evidence'])} |")
    return "\n".join(lines)


def _flatten(d: dict, prefix: str = "") -> list[tuple[str, str]]:
    out = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v and all(not isinstance(x, dict) for x in v.values()) \
                and len(v) > 4:
            out += _flatten(v, key + ".")
        elif isinstance(v, dict):
            out.append((key, ", ".join(f"{a}={b}" for a, b in v.items()) or "none"))
        else:
            out.append((key, str(v)))
    return out


def render_settings(settings: dict) -> str:
    """The given and chosen settings, and the reasons, as markdown."""
    lines = ["| | setting | value |", "|---|---|---|"]
    for group in ("given", "chosen", "derived"):
        for k, v in _flatten(settings.get(group, {})):
            lines.append(f"| {group} | `{k}` | {_md(v)} |")
    lines += ["", "Why the chosen values:", ""]
    lines += [f"- `{k}`: {v}" for k, v in settings.get("why", {}).items()]
    return "\n".join(lines)


def render_run(meta: dict) -> str:
    """The command, wall time, run counts and versions, as markdown."""
    lines = [
        "```",
        meta["command"],
        "```",
        "",
        f"- wall time {meta['wall_time_s']:.0f} s on {_where(meta)}, "
        f"{meta['n_runs']} closed-loop runs"
        + (f" ({meta['resumed_runs']} of them from an interrupted earlier invocation)"
           if meta.get("resumed_runs") else "")
        + f"; table and figure runs {meta['duration']:g} s"
        + (f", sensitivity runs {meta['grid']['duration']:g} s" if meta.get("grid") else "")
        + ("; **--quick**" if meta.get("quick") else ""),
        f"- tail window: the second half of each run (t ≥ {paper.TAIL_FRACTION:g} × duration)",
        "- versions: " + ", ".join(f"{k} {v}" for k, v in meta["versions"].items()),
    ]
    return "\n".join(lines)


def _where(meta: dict) -> str:
    """Where the runs ran (results.json of aprmpc 0.1 had a process count, ``jobs``)."""
    if "workers" in meta:
        return str(meta["workers"])
    return f"{meta.get('jobs', '?')} worker process(es)"


def render_blocks(results: dict) -> dict[str, str]:
    """Every generated markdown block, from ``results`` (as in results.json) alone."""
    tables = build_tables(results)
    verdicts = build_verdicts(tables)
    blocks = {"run": render_run(results["meta"]),
              "settings": render_settings(results["settings"]),
              "verdicts": render_verdicts(verdicts)}
    for name in BLOCKS:
        if name in tables:
            blocks[name] = render_table(tables[name])
        elif name not in blocks:
            blocks[name] = "*not run (--no-grid)*"
    return blocks


def fill_markers(text: str, blocks: dict[str, str]) -> str:
    """Replace the content between each block's BEGIN/END markers.

    Raises
    ------
    ValueError
        A block's markers are missing.
    """
    missing = []
    for name, body in blocks.items():
        pat = re.compile(re.escape(_BEGIN.format(name)) + r".*?" + re.escape(_END.format(name)),
                         re.DOTALL)
        if not pat.search(text):
            missing.append(name)
            continue
        text = pat.sub(lambda _m, n=name, b=body: f"{_BEGIN.format(n)}\n{b}\n{_END.format(n)}",
                       text)
    if missing:
        raise ValueError(f"markers missing for blocks: {', '.join(missing)}")
    return text


def extract_block(text: str, name: str) -> str:
    """The content between a block's markers (without the marker lines)."""
    m = re.search(re.escape(_BEGIN.format(name)) + r"\n(.*?)\n" + re.escape(_END.format(name)),
                  text, re.DOTALL)
    if not m:
        raise ValueError(f"no generated block {name!r}")
    return m.group(1)


def report_markdown(results: dict) -> str:
    """OUT/REPORT.md: settings first, then every table, the verdicts and the figures."""
    blocks = render_blocks(results)
    parts = ["# Reproduction of Jiang, Wu, Sui (Processes 2025), §5", "",
             "Generated by `scripts/reproduce_paper.py`; see docs/REPRODUCTION.md for the "
             "discussion.", ""]
    titles = {"run": "Run", "settings": "Settings", "table2": "Table 2",
              "table2_disturbed": "Table 2 under disturbance", "sec53": "§5.3 error ranges",
              "table3": "Table 3", "table3_extended": "Table 3 extended",
              "sensitivity": "Sensitivity", "verdicts": "Verdicts"}
    for name in BLOCKS:
        parts += [f"## {titles[name]}", "", _BEGIN.format(name), blocks[name],
                  _END.format(name), ""]
    parts += ["## Figures", ""]
    for fig in results["figures"].values():
        parts += [f"### {fig['title']}", "", f"![{fig['title']}]({fig['file']})", ""]
    return "\n".join(parts)
