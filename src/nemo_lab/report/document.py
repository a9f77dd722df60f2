"""A report as a list of blocks (headings, paragraphs, lists, tables, images), written out as
Markdown and as one self-contained HTML page (styles inline, images embedded), so both say
exactly the same."""

from __future__ import annotations

import base64
import html
import re
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class Document:
    title: str
    blocks: list[tuple] = field(default_factory=list)

    def heading(self, text: str) -> None:
        self.blocks.append(("h2", text))

    def paragraph(self, text: str) -> None:
        self.blocks.append(("p", text))

    def items(self, lines: list[str]) -> None:
        if lines:
            self.blocks.append(("ul", lines))

    def table(self, header: list[str], rows: list[list[str]]) -> None:
        self.blocks.append(("table", header, rows))

    def image(self, caption: str, path: str) -> None:
        self.blocks.append(("img", caption, path))

    def markdown(self) -> str:
        out = [f"# {self.title}", ""]
        for kind, *body in self.blocks:
            if kind == "h2":
                out += [f"## {body[0]}", ""]
            elif kind == "p":
                out += [body[0], ""]
            elif kind == "ul":
                out += [f"- {line}" for line in body[0]] + [""]
            elif kind == "table":
                header, rows = body
                out.append("| " + " | ".join(header) + " |")
                out.append("|" + "---|" * len(header))
                out += ["| " + " | ".join(row) + " |" for row in rows]
                out.append("")
            elif kind == "img":
                out += [f"![{body[0]}]({body[1]})", ""]
        return "\n".join(out)

    def html(self, folder: Path) -> str:
        """The page; images (paths relative to ``folder``) are embedded as data URLs."""
        parts = [f"<h1>{_inline(self.title)}</h1>"]
        for kind, *body in self.blocks:
            if kind == "h2":
                parts.append(f"<h2>{_inline(body[0])}</h2>")
            elif kind == "p":
                parts.append(f"<p>{_inline(body[0])}</p>")
            elif kind == "ul":
                parts.append("<ul>" + "".join(f"<li>{_inline(x)}</li>" for x in body[0]) + "</ul>")
            elif kind == "table":
                header, rows = body
                head = "".join(f"<th>{_inline(h)}</th>" for h in header)
                lines = "".join(
                    "<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in row) + "</tr>"
                    for row in rows
                )
                parts.append(f"<table><thead><tr>{head}</tr></thead><tbody>{lines}</tbody></table>")
            elif kind == "img":
                data = base64.b64encode((folder / body[1]).read_bytes()).decode()
                parts.append(
                    f'<figure><img alt="{html.escape(body[0])}" src="data:image/png;base64,{data}">'
                    f"<figcaption>{_inline(body[0])}</figcaption></figure>"
                )
        style = (
            "body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em}"
            "table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #ccc;"
            "padding:3px 6px;text-align:right}td:first-child,th:first-child{text-align:left}"
            "img{max-width:100%}code{background:#f3f3f3;padding:0 3px}"
        )
        body = "\n".join(parts)
        return (
            f'<!doctype html><html><head><meta charset="utf-8"><title>{html.escape(self.title)}'
            f"</title><style>{style}</style></head><body>{body}</body></html>\n"
        )


def _inline(text: str) -> str:
    """The little Markdown a report uses (**bold**, `code`) as HTML; everything else escaped."""
    escaped = html.escape(text)
    escaped = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", escaped)
    return re.sub(r"`(.+?)`", r"<code>\1</code>", escaped)
