"""The report's blocks as Markdown (report.md) and as one self-contained HTML file (report.html).

A Block is one piece of the report: a heading, a paragraph, a list, a table or a figure. The two
renderers show the same blocks in the same order; neither computes anything.
"""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field

import pandas as pd


@dataclass
class Block:
    """One piece of the report, rendered to Markdown and to HTML alike."""

    kind: str                      # h1, h2, h3, p, list, table, figure
    text: str = ""
    items: list[str] = field(default_factory=list)
    table: pd.DataFrame | None = None
    figure: str = ""               # figures/<figure>.png|svg


def _md_table(frame: pd.DataFrame) -> str:
    def cell(v: object) -> str:
        return str(v).replace("|", "\\|").replace("\n", " ")

    lines = ["| " + " | ".join(cell(c) for c in frame.columns) + " |",
             "| " + " | ".join("---" for _ in frame.columns) + " |"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |"
              for row in frame.itertuples(index=False)]
    return "\n".join(lines)


def render_markdown(blocks: list[Block]) -> str:
    """The blocks as Markdown, figures linked as figures/<name>.png."""
    out = []
    for b in blocks:
        if b.kind in ("h1", "h2", "h3"):
            out.append("#" * int(b.kind[1]) + " " + b.text)
        elif b.kind == "p":
            out.append(b.text)
        elif b.kind == "list":
            out.append("\n".join(f"- {item}" for item in b.items))
        elif b.kind == "table":
            out.append(_md_table(b.table))
        elif b.kind == "figure":
            out.append(f"![{b.text}](figures/{b.figure}.png)\n\n*{b.text}* "
                       f"([SVG](figures/{b.figure}.svg))")
    return "\n\n".join(out) + "\n"


HTML_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1400px; padding: 0 1em;
       color: #222; line-height: 1.45; }
table { border-collapse: collapse; margin: 0.6em 0 1.4em; font-size: 0.88em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.55em; text-align: left; vertical-align: top; }
th { background: #f3f3f3; }
figure { margin: 1em 0 2em; }
figure img { max-width: 100%; height: auto; }
figcaption { font-style: italic; color: #444; }
"""


def render_html(blocks: list[Block], figures: dict[str, dict[str, bytes]], title: str) -> str:
    """The blocks as one self-contained HTML file: figures inline as base64 SVG, no links out."""
    esc = html.escape
    out = [f"<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
           f"<title>{esc(title)}</title>\n<style>{HTML_STYLE}</style>\n</head>\n<body>"]
    for b in blocks:
        if b.kind in ("h1", "h2", "h3"):
            out.append(f"<{b.kind}>{esc(b.text)}</{b.kind}>")
        elif b.kind == "p":
            out.append(f"<p>{esc(b.text)}</p>")
        elif b.kind == "list":
            out.append("<ul>" + "".join(f"<li>{esc(i)}</li>" for i in b.items) + "</ul>")
        elif b.kind == "table":
            head = "".join(f"<th>{esc(str(c))}</th>" for c in b.table.columns)
            body = "".join("<tr>" + "".join(f"<td>{esc(str(v))}</td>" for v in row) + "</tr>"
                           for row in b.table.itertuples(index=False))
            out.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        elif b.kind == "figure":
            # a data URI keeps each SVG's internal ids apart, which inline <svg> would not
            data = base64.b64encode(figures[b.figure]["svg"]).decode("ascii")
            out.append(f"<figure><img alt=\"{esc(b.text)}\" "
                       f"src=\"data:image/svg+xml;base64,{data}\">"
                       f"<figcaption>{esc(b.text)}</figcaption></figure>")
    out.append("</body>\n</html>\n")
    return "\n".join(out)
