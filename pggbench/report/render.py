"""The report's blocks as Markdown (report.md) and as one self-contained HTML file (report.html).

A Block is one piece of the report: a heading, a paragraph, a note, a list, a table, a command,
a figure, a group of blocks, or a grid of such blocks side by side (figures, small tables). The
two renderers show the same blocks in the same order; neither computes anything. Text may hold
`code` spans: Markdown keeps them, HTML shows them as <code>.
"""

from __future__ import annotations

import base64
import html
import re
from dataclasses import dataclass, field

import pandas as pd


@dataclass
class Block:
    """One piece of the report, rendered to Markdown and to HTML alike."""

    kind: str  # h1, h2, h3, p, note, list, table, code, figure, group, grid
    text: str = ""  # a heading's, paragraph's or note's text; a figure's caption
    items: list[str] = field(default_factory=list)
    table: pd.DataFrame | None = None
    figure: str = ""  # figures/<figure>.png|svg|pdf
    # a group's blocks (one under the other), a grid's (side by side, as the width allows)
    children: list[Block] = field(default_factory=list)
    wide: bool = False  # in a grid: spans the whole row (a figure of several panels)
    wrap: tuple[str, ...] = ()  # a table's columns of prose, which may wrap (numbers never do)


def _md_table(frame: pd.DataFrame) -> str:
    def cell(v: object) -> str:
        return str(v).replace("|", "\\|").replace("\n", " ")

    lines = [
        "| " + " | ".join(cell(c) for c in frame.columns) + " |",
        "| " + " | ".join("---" for _ in frame.columns) + " |",
    ]
    lines += [
        "| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)
    ]
    return "\n".join(lines)


def _md_block(b: Block) -> str:
    if b.kind in ("h1", "h2", "h3"):
        return "#" * int(b.kind[1]) + " " + b.text
    if b.kind == "p":
        return b.text
    if b.kind == "note":
        return "> " + b.text
    if b.kind == "list":
        return "\n".join(f"- {item}" for item in b.items)
    if b.kind == "table":
        return _md_table(b.table)
    if b.kind == "code":
        return (f"{b.items[0]}\n\n" if len(b.items) > 1 else "") + f"```\n{b.text}\n```"
    if b.kind == "figure":
        return (
            f"![{b.text}](figures/{b.figure}.png)\n\n*{b.text}* "
            f"([SVG](figures/{b.figure}.svg), [PDF](figures/{b.figure}.pdf))"
        )
    if b.kind in ("grid", "group"):
        return "\n\n".join(_md_block(c) for c in b.children)
    raise ValueError(f"unknown block kind {b.kind!r}")


def render_markdown(blocks: list[Block]) -> str:
    """The blocks as Markdown, figures linked as figures/<name>.png (SVG and PDF beside)."""
    return "\n\n".join(_md_block(b) for b in blocks) + "\n"


HTML_STYLE = """
body { font: 15px/1.5 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; color: #1f2328;
       margin: 0; background: #fff; }
main { max-width: 1480px; margin: 0 auto; padding: 1.2em 2em 3em; }
h1 { font-size: 1.55em; margin: 0.3em 0 0.2em; }
h2 { font-size: 1.25em; margin: 1.8em 0 0.6em; padding-bottom: 0.2em;
     border-bottom: 1px solid #d0d7de; }
h3 { font-size: 1.02em; margin: 1.2em 0 0.3em; }
p, ul { max-width: 72em; }
li { margin: 0.25em 0; }
.grid { display: grid; gap: 1.2em 2.2em; align-items: start;
        grid-template-columns: repeat(auto-fit, minmax(min(100%, 560px), 1fr)); }
.grid > .wide { grid-column: 1 / -1; }
.grid h3 { margin-top: 0.2em; }
figure { margin: 0.4em 0 1em; }
figure img { display: block; width: 100%; height: auto; }
.grid > .wide img { max-width: 1200px; }
figcaption { font-size: 0.86em; color: #57606a; margin-top: 0.3em; max-width: 60em; }
.scroll { overflow-x: auto; margin: 0.3em 0 1.1em; }
table { border-collapse: collapse; font-size: 0.88em; font-variant-numeric: tabular-nums; }
th, td { padding: 0.28em 0.75em 0.28em 0; text-align: left; vertical-align: top;
         border-bottom: 1px solid #e3e6ea; }
th { font-weight: 600; border-bottom: 1.5px solid #8c959f; vertical-align: bottom; }
td { white-space: nowrap; }
td.text { white-space: normal; min-width: 14em; max-width: 40em; }
p.note { background: #fff8e5; border-left: 4px solid #d4a72c; padding: 0.45em 0.9em;
         font-size: 0.94em; }
pre { background: #f6f8fa; border: 1px solid #e3e6ea; padding: 0.6em 0.9em; font-size: 0.84em;
      white-space: pre-wrap; overflow-wrap: anywhere; margin: 0.3em 0 0.9em; }
code { font-family: ui-monospace, SFMono-Regular, Menlo, Consolas, monospace; font-size: 0.92em; }
.caption { font-size: 0.86em; color: #57606a; margin: 0.4em 0 0; }
"""


def _inline(text: str) -> str:
    """Text as HTML: escaped, `code` spans as <code>."""
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", html.escape(text))


def _html_table(b: Block) -> str:
    esc = html.escape
    wrap = [str(c) in b.wrap for c in b.table.columns]
    head = "".join(f"<th>{esc(str(c))}</th>" for c in b.table.columns)
    body = "".join(
        "<tr>"
        + "".join(
            f'<td class="text">{esc(str(v))}</td>' if w else f"<td>{esc(str(v))}</td>"
            for v, w in zip(row, wrap)
        )
        + "</tr>"
        for row in b.table.itertuples(index=False)
    )
    return (
        f'<div class="scroll"><table><thead><tr>{head}</tr></thead>'
        f"<tbody>{body}</tbody></table></div>"
    )


def _html_block(b: Block, figures: dict[str, dict[str, bytes]]) -> str:
    esc = html.escape
    if b.kind in ("h1", "h2", "h3"):
        return f"<{b.kind}>{_inline(b.text)}</{b.kind}>"
    if b.kind == "p":
        return f"<p>{_inline(b.text)}</p>"
    if b.kind == "note":
        return f'<p class="note">{_inline(b.text)}</p>'
    if b.kind == "list":
        return "<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in b.items) + "</ul>"
    if b.kind == "table":
        return _html_table(b)
    if b.kind == "code":
        caption = f'<p class="caption">{_inline(b.items[0])}</p>' if len(b.items) > 1 else ""
        return f"{caption}<pre><code>{esc(b.text)}</code></pre>"
    if b.kind == "figure":
        # a data URI keeps each SVG's internal ids apart, which inline <svg> would not
        data = base64.b64encode(figures[b.figure]["svg"]).decode("ascii")
        cls = ' class="wide"' if b.wide else ""
        return (
            f'<figure{cls}><img alt="{esc(b.text)}" '
            f'src="data:image/svg+xml;base64,{data}">'
            f"<figcaption>{_inline(b.text)}</figcaption></figure>"
        )
    if b.kind == "group":
        wide = ' class="wide"' if b.wide else ""
        return f"<div{wide}>" + "".join(_html_block(c, figures) for c in b.children) + "</div>"
    if b.kind == "grid":
        return (
            '<div class="grid">'
            + "".join(
                _html_block(
                    c
                    if c.kind in ("figure", "group")
                    else Block("group", children=[c], wide=c.wide),
                    figures,
                )
                for c in b.children
            )
            + "</div>"
        )
    raise ValueError(f"unknown block kind {b.kind!r}")


def render_html(blocks: list[Block], figures: dict[str, dict[str, bytes]], title: str) -> str:
    """The blocks as one self-contained HTML file: figures inline as base64 SVG, no links out."""
    out = [
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>{html.escape(title)}</title>\n<style>{HTML_STYLE}</style>\n</head>\n"
        "<body>\n<main>"
    ]
    out += [_html_block(b, figures) for b in blocks]
    out.append("</main>\n</body>\n</html>\n")
    return "\n".join(out)
