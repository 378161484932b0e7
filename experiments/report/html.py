"""report.html: the report as one self-contained page, figures embedded.

The page is ``report.md`` converted (headings, paragraphs, lists, tables, images: the subset
the report writes), so the two never say different things. Every image is embedded as a
``data:`` URI; the automaton is the inline ``machine.svg``, in which hovering a state (its
``<g id="state-q<k>">``) shows the state's thumbnail and description (a small inline script;
each state group also carries a ``<title>`` for readers without scripts). Nothing is fetched
from the network.
"""

from __future__ import annotations

import base64
import html
import json
import re
from collections.abc import Mapping
from pathlib import Path

__all__ = ["markdown_to_html", "report_html"]

_MIME = {".png": "image/png", ".gif": "image/gif", ".svg": "image/svg+xml"}
_IMG = re.compile(r"^!\[([^\]]*)\]\(([^)]+)\)$")
_STYLE = """
body { font-family: Helvetica, Arial, sans-serif; max-width: 1200px; margin: 2em auto;
       padding: 0 1em; color: #222; line-height: 1.45; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.88em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.5em; text-align: left; }
th { background: #f2f2f2; }
figure { margin: 1em 0; }
figure img, figure svg { max-width: 100%; height: auto; }
figcaption { font-size: 0.9em; color: #444; font-style: italic; }
code { background: #f4f4f4; padding: 0 0.2em; }
#state-tip { position: fixed; display: none; background: #fff; border: 1px solid #888;
             padding: 6px; font-size: 12px; max-width: 260px; pointer-events: none;
             box-shadow: 2px 2px 6px rgba(0,0,0,0.3); z-index: 10; }
#state-tip img { width: 240px; display: block; }
g[id^="state-q"] { cursor: pointer; }
figure svg text { pointer-events: none; }  /* a state's label must not hide it from the hover */
"""
_SCRIPT = """
(function () {
  var data = JSON.parse(document.getElementById('state-data').textContent);
  var tip = document.getElementById('state-tip');
  var n = 0;
  document.querySelectorAll('g[id^="state-q"]').forEach(function (g) {
    var d = data[g.id.slice(7)];  // "state-q12" -> "12"
    if (!d) { return; }
    g.addEventListener('mousemove', function (ev) {
      tip.innerHTML = (d.img ? '<img alt="" src="' + d.img + '">' : '') +
        '<b>q' + d.q + '</b>: ' + d.text;
      tip.style.left = (ev.clientX + 14) + 'px';
      tip.style.top = (ev.clientY + 14) + 'px';
      tip.style.display = 'block';
    });
    g.addEventListener('mouseleave', function () { tip.style.display = 'none'; });
    n += 1;
  });
  document.body.setAttribute('data-hover-states', String(n));
})();
"""


def _data_uri(path: Path) -> str:
    mime = _MIME.get(path.suffix.lower(), "application/octet-stream")
    return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _inline(text: str) -> str:
    """Escape, then the inline Markdown the report uses: `code`, **bold**, *italic*."""
    t = html.escape(text, quote=False)
    t = re.sub(r"`([^`]+)`", r"<code>\1</code>", t)
    t = re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", t)
    return re.sub(r"(?<![\w*])\*([^*]+)\*(?![\w*])", r"<i>\1</i>", t)


def _table(rows: list[str]) -> str:
    cells = [[c.strip() for c in r.strip().strip("|").split("|")] for r in rows]
    head, body = cells[0], [c for c in cells[2:]]
    out = ["<table>", "<tr>" + "".join(f"<th>{_inline(c)}</th>" for c in head) + "</tr>"]
    out += ["<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in body]
    return "\n".join([*out, "</table>"])


def _svg_with_titles(svg: str, titles: Mapping[int, str]) -> str:
    """The SVG without its XML prologue, each state group given a ``<title>`` (its text)."""
    svg = svg[svg.index("<svg") :]
    # matplotlib's RDF metadata names vocabularies by URL; nothing to show, and a page that holds
    # no http(s) reference is easier to check for being offline.
    svg = re.sub(r"<metadata>.*?</metadata>", "", svg, flags=re.S)

    def add(m: re.Match) -> str:
        q = int(m.group(1))
        t = titles.get(q)
        return m.group(0) + (f"<title>{html.escape(t)}</title>" if t else "")

    return re.sub(r'<g id="state-q(\d+)"[^>]*>', add, svg)


def markdown_to_html(
    text: str, run_dir: Path, *, inline_svg: Mapping[str, str], captions: Mapping[str, str]
) -> str:
    """The body HTML of the report's Markdown: images embedded (``inline_svg`` replaces an image
    file by SVG markup), an image's caption from ``captions`` as its ``<figcaption>``."""
    out: list[str] = []
    lines = text.splitlines()
    i = 0
    para: list[str] = []

    def flush() -> None:
        if para:
            out.append("<p>" + _inline(" ".join(para)) + "</p>")
            para.clear()

    while i < len(lines):
        line = lines[i].rstrip()
        m = _IMG.match(line.strip())
        if not line.strip():
            flush()
        elif line.startswith("#"):
            flush()
            level = len(line) - len(line.lstrip("#"))
            out.append(f"<h{level}>{_inline(line[level:].strip())}</h{level}>")
        elif line.startswith("|"):
            flush()
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append(lines[i])
                i += 1
            out.append(_table(rows))
            continue
        elif line.startswith("- "):
            flush()
            items = []
            while i < len(lines) and lines[i].startswith("- "):
                items.append(f"<li>{_inline(lines[i][2:])}</li>")
                i += 1
            out.append("<ul>" + "".join(items) + "</ul>")
            continue
        elif m:
            flush()
            alt, name = m.group(1), m.group(2)
            cap = captions.get(name, "")
            if name in inline_svg:
                body = inline_svg[name]
            else:
                body = f'<img alt="{html.escape(alt)}" src="{_data_uri(run_dir / name)}">'
            fig = f'<figure data-file="{html.escape(name)}">{body}'
            if cap:
                fig += f"<figcaption>{_inline(cap)}</figcaption>"
                j = i + 1
                while j < len(lines) and not lines[j].strip():
                    j += 1
                if j < len(lines) and lines[j].strip() == f"*{cap}*":
                    i = j  # the Markdown's own caption line: shown once, as the figcaption
            out.append(fig + "</figure>")
        else:
            para.append(line.strip())
        i += 1
    flush()
    return "\n".join(out)


def report_html(
    title: str,
    markdown: str,
    run_dir: Path,
    *,
    captions: Mapping[str, str],
    svg_file: str | None,
    svg_replaces: str,
    states: Mapping[int, tuple[str, str | None]],
) -> str:
    """The whole page. ``svg_file`` (e.g. machine.svg) is inlined where the Markdown shows
    ``svg_replaces`` (machine.png); ``states``: {q: (hover text, thumbnail file or None)}."""
    titles = {q: f"q{q}: {t}" for q, (t, _) in states.items()}
    inline = {}
    if svg_file is not None:
        inline[svg_replaces] = _svg_with_titles((run_dir / svg_file).read_text(), titles)
    data = {
        str(q): {"q": q, "text": t, "img": _data_uri(run_dir / f) if f else ""}
        for q, (t, f) in sorted(states.items())
    }
    body = markdown_to_html(markdown, run_dir, inline_svg=inline, captions=captions)
    state_json = json.dumps(data, sort_keys=True).replace("</", "<\\/")
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{html.escape(title)}</title>\n<style>{_STYLE}</style>\n</head>\n<body>\n"
        f'{body}\n<div id="state-tip"></div>\n'
        f'<script type="application/json" id="state-data">{state_json}</script>\n'
        f"<script>{_SCRIPT}</script>\n</body>\n</html>\n"
    )
