"""The automaton drawn so that a push reads left to right (issue 14, item 3).

Edges are aggregated per state pair, ``p(q' | q) = Σ_{x,y} n(q, x, y, q') / Σ n(q, ·)``
(cryssmex.md §2). The polyflap is sampled every 0.1 s, so most events stay in their state and
p(q'|q) of every other edge is small; an edge is therefore drawn by where the push goes when it
leaves q, ``p(q' | q, q' != q)`` (width and opacity grow with it; rare ones, below ``RARE``, thin,
dashed and faded), and the self-loop's p(q|q) is written beside the state (↺). States carry their description (``experiments.report.states``) and are
coloured by their tilt θ. Two readings, ``[report] automaton``:

* ``"moore"`` (the seed paper's Fig. 2): each state shows the outputs with which it is entered,
  each edge a box of the input symbols that take it;
* ``"mealy"``: each edge shows "output: input symbols".

Layout: Graphviz ``dot`` when it is on PATH (``[report] layout = "auto"`` or ``"graphviz"``),
ranked left to right by the states' typical time of visit; otherwise (or ``"dynamics"``) the
project's own: x = typical time of visit (s), y = mean tilt θ (rad), overlaps pushed apart.
``machine.dot`` (the same graph, with the descriptions as tooltips) is always written.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

import numpy as np

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.report.figures import Figure, pyplot, save_figure
from experiments.report.states import StateInfo, visit_order

__all__ = [
    "RARE",
    "Edge",
    "automaton_dot",
    "draw_automaton",
    "drawn_states",
    "dynamics_positions",
    "graphviz_positions",
    "machine_edges",
]

# An edge that takes less than this share of the events leaving its state is "rare" (in the
# smoke and paper machines mostly transitions seen once or twice): thin, dashed, faded, and left
# out of Graphviz's ranking so that it does not bend the left-to-right reading.
RARE = 0.05
# Edges taking at least this share are labelled with their symbols (the others keep only their
# width: labelled all, the paper machine's picture was a wall of text).
LABELLED = 0.2
_TIME_RANKS = 8  # Graphviz ranks: the typical time of visit cut into this many columns


@dataclasses.dataclass(frozen=True)
class Edge:
    """q -> q2 with its events, p(q2 | q), p(q2 | q, q left) (``leave``; NaN for the self-loop)
    and {y: sorted input symbols x} it carries."""

    q: int
    q2: int
    count: int
    prob: float
    leave: float
    by_output: dict[int, tuple[int, ...]]

    @property
    def inputs(self) -> tuple[int, ...]:
        return tuple(sorted({x for xs in self.by_output.values() for x in xs}))


def machine_edges(machine: cx.Machine) -> list[Edge]:
    """Every state pair with observed transitions, sorted by (q, q2)."""
    t = machine.transitions
    counts: dict[tuple[int, int], int] = collections.Counter()
    by: dict[tuple[int, int], dict[int, set[int]]] = collections.defaultdict(
        lambda: collections.defaultdict(set)
    )
    out: dict[int, int] = collections.Counter()
    for q, x, y, q2, n in zip(t.q, t.x, t.y, t.next_q, t.count, strict=True):
        if n > 0:
            counts[(int(q), int(q2))] += int(n)
            by[(int(q), int(q2))][int(y)].add(int(x))
            out[int(q)] += int(n)
    stay = {q: n for (q, q2), n in counts.items() if q == q2}
    return [
        Edge(
            q,
            q2,
            n,
            n / out[q],
            math.nan if q == q2 else n / (out[q] - stay.get(q, 0)),
            {y: tuple(sorted(xs)) for y, xs in sorted(by[(q, q2)].items())},
        )
        for (q, q2), n in sorted(counts.items())
    ]


def drawn_states(infos: Sequence[StateInfo], limit: int, initial: int) -> list[int]:
    """The ``limit`` most visited states (the resting state always among them), sorted by id."""
    top = visit_order(infos)[:limit]
    if initial not in top and top:
        top = [initial, *top[:-1]]
    return sorted(top)


def _label(y: int) -> str:
    v = mp.LABELS[int(y)]
    return f"{v:+g}" if v else "0"


def _inputs_text(xs: Sequence[int]) -> str:
    """Input symbols as runs: 3,4,5,9 -> "3-5,9"; long lists keep their first runs and a count."""
    runs: list[str] = []
    start = prev = None
    for x in [*list(xs), None]:
        if x is not None and prev is not None and x == prev + 1:
            prev = x
            continue
        if start is not None:
            runs.append(str(start) if start == prev else f"{start}-{prev}")
        start = prev = x
    text = ",".join(runs)
    if len(runs) > 4:
        text = ",".join(runs[:3]) + f",… ({len(xs)})"
    return text


def _entry_text(info: StateInfo) -> str:
    outs = sorted(info.entry_outputs.items(), key=lambda kv: -kv[1])
    return "y " + " ".join(k for k, _ in outs) if outs else "y –"


def _edge_text(e: Edge, kind: str) -> str:
    w = e.prob if e.q == e.q2 else e.leave
    if kind == "moore":
        return f"[{_inputs_text(e.inputs)}] {w:.2f}"
    lines = [f"{_label(y)}: {_inputs_text(xs)}" for y, xs in e.by_output.items()]
    return "\n".join(lines) + f"\np {w:.2f}"


def _tilt_colour(theta: float, fallen: float) -> str:
    """Hex colour of a tilt θ (rad): blue tipped back, white upright, red fallen over."""
    from matplotlib import colormaps
    from matplotlib.colors import TwoSlopeNorm, to_hex

    norm = TwoSlopeNorm(vcenter=0.0, vmin=-0.6, vmax=max(fallen, 0.1))
    return to_hex(colormaps["coolwarm"](norm(float(np.clip(theta, -0.6, fallen)))))


def _time_ranks(infos: Sequence[StateInfo], states: Sequence[int]) -> dict[int, int]:
    """Column 0.._TIME_RANKS-1 of each state by its mean time fraction of the push."""
    return {
        q: min(int(max(infos[q].mean_time_fraction, 0.0) * _TIME_RANKS), _TIME_RANKS - 1)
        if infos[q].frames
        else _TIME_RANKS - 1
        for q in states
    }


def _dot_quote(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def automaton_dot(
    infos: Sequence[StateInfo],
    edges: Sequence[Edge],
    states: Sequence[int],
    *,
    kind: str,
    initial: int,
    fallen: float,
) -> str:
    """Graphviz text of the drawn states: ranks by time of visit (left to right), nodes with
    description and (Moore) outputs on entry, edges weighted by p(q'|q) with rare ones faded and
    left out of the ranking (``constraint=false``)."""
    from experiments.report.states import short_text

    sset = set(states)
    lines = [
        f"digraph {kind} {{",
        "  rankdir=LR; nodesep=0.25; ranksep=0.6; newrank=true;",
        '  node [shape=circle, style=filled, fontname="Helvetica", fontsize=10, fixedsize=true,'
        " width=0.9];",
        '  edge [fontname="Helvetica", fontsize=8, arrowsize=0.6];',
    ]
    ranks = _time_ranks(infos, states)
    for r in range(_TIME_RANKS):
        members = [f"q{q}" for q in states if ranks[q] == r]
        if members:
            lines.append(f"  {{ rank=same; {'; '.join(members)}; }}")
    for q in states:
        info = infos[q]
        label = f"q{q}\n{info.description}"
        if kind == "moore":
            label += "\n" + _entry_text(info)
        attrs = {
            "label": label,
            "tooltip": f"q{q}: {short_text(info)}",
            "fillcolor": _tilt_colour(info.tilt_rad, fallen),
            "penwidth": "2.5" if q == initial else "1",
        }
        lines.append(f"  q{q} [{', '.join(f'{k}={_dot_quote(v)}' for k, v in attrs.items())}];")
    for e in edges:
        if e.q not in sset or e.q2 not in sset:
            continue
        w = e.prob if e.q == e.q2 else e.leave
        alpha = round(255 * (0.25 + 0.75 * w))
        attrs = {
            "penwidth": f"{0.5 + 3.5 * w:.2f}",
            "color": f"#333333{alpha:02x}",
            "tooltip": f"q{e.q} -> q{e.q2}: p {e.prob:.3f} ({w:.3f} of the events leaving "
            f"q{e.q}), {e.count} events",
        }
        if w < RARE:
            attrs["style"] = "dashed"
            attrs["constraint"] = "false"
        if w >= LABELLED:
            attrs["label"] = _edge_text(e, kind)
        lines.append(
            f"  q{e.q} -> q{e.q2} [{', '.join(f'{k}={_dot_quote(v)}' for k, v in attrs.items())}];"
        )
    lines.append("}")
    return "\n".join(lines) + "\n"


def graphviz_positions(dot_text: str) -> dict[int, tuple[float, float]] | None:
    """Node centres (inches) of Graphviz ``dot``'s layout of ``dot_text``, or None without ``dot``
    (or when it fails)."""
    exe = shutil.which("dot")
    if exe is None:
        return None
    try:
        r = subprocess.run(
            [exe, "-Tplain"],
            input=dot_text,
            capture_output=True,
            text=True,
            timeout=120,
            check=True,
        )
    except (subprocess.SubprocessError, OSError):
        return None
    pos = {}
    for line in r.stdout.splitlines():
        parts = line.split()
        if len(parts) >= 4 and parts[0] == "node" and parts[1].startswith("q"):
            pos[int(parts[1][1:])] = (float(parts[2]), float(parts[3]))
    return pos


def dynamics_positions(
    infos: Sequence[StateInfo], states: Sequence[int]
) -> dict[int, tuple[float, float]]:
    """(typical time of visit in s, mean tilt θ in rad) of each state, overlaps pushed apart.

    Two states closer than one node (1/14 of the time span by 1/10 of the tilt span) are moved
    apart vertically, most visited staying put, until none overlap (at most 200 sweeps).
    """
    xy = {
        q: (
            infos[q].mean_time_s if infos[q].frames else 0.0,
            infos[q].mean_tilt_rad if infos[q].frames else 0.0,
        )
        for q in states
    }
    xs = [p[0] for p in xy.values()]
    ys = [p[1] for p in xy.values()]
    dx = max(max(xs, default=1) - min(xs, default=0), 1e-6) / 14
    dy = max(max(ys, default=1) - min(ys, default=0), 0.3) / 10
    order = sorted(states, key=lambda q: (-infos[q].frames, q))
    pos = {q: list(xy[q]) for q in states}
    for _ in range(200):
        moved = False
        for i, a in enumerate(order):
            for b in order[i + 1 :]:
                pa, pb = pos[a], pos[b]
                if abs(pa[0] - pb[0]) < dx and abs(pa[1] - pb[1]) < dy:
                    pb[1] = pa[1] + (dy if pb[1] >= pa[1] else -dy)  # b is the less visited
                    moved = True
        if not moved:
            break
    return {q: (p[0], p[1]) for q, p in pos.items()}


def draw_automaton(
    infos: Sequence[StateInfo],
    edges: Sequence[Edge],
    states: Sequence[int],
    *,
    kind: str,
    initial: int,
    fallen: float,
    positions: dict[int, tuple[float, float]],
    engine: str,
    n_states: int,
    png: Path,
    svg: Path,
    dpi: int,
) -> Figure:
    """machine.png and machine.svg (the same drawing; each state a ``<g id="state-q<k>">`` in
    the SVG, for the HTML report's hover); returns the PNG's Figure record."""
    plt = pyplot()
    n = len(states)
    sset = set(states)
    width = min(7.0 + 0.32 * n, 20.0)
    height = min(4.8 + 0.2 * n, 13.0)
    fig, ax = plt.subplots(figsize=(width, height), dpi=dpi)
    node_pt = 26.0 if n <= 20 else 20.0  # marker radius in points
    shown = [e for e in edges if e.q in sset and e.q2 in sset]
    loops = {e.q: e.prob for e in shown if e.q == e.q2}
    for e in sorted((e for e in shown if e.q != e.q2), key=lambda e: e.leave):  # heavy on top
        p1, p2 = positions[e.q], positions[e.q2]
        rare = e.leave < RARE
        ax.annotate(
            "",
            xy=p2,
            xytext=p1,
            arrowprops={
                "arrowstyle": "-|>",
                "connectionstyle": "arc3,rad=0.18",
                "shrinkA": node_pt,
                "shrinkB": node_pt,
                "lw": 0.4 + 3.0 * e.leave,
                "ls": "--" if rare else "-",
                "color": "#333333",
                "alpha": 0.2 + 0.8 * e.leave,
                "mutation_scale": 8 + 6 * e.leave,
            },
            zorder=1,
        )
        if e.leave >= LABELLED:
            mx = (p1[0] + p2[0]) / 2
            my = (p1[1] + p2[1]) / 2
            ax.annotate(
                _edge_text(e, kind),
                (mx, my),
                fontsize=5.5,
                ha="center",
                va="center",
                color="#222222",
                bbox={
                    "fc": "white",
                    "ec": "#999999" if kind == "moore" else "none",
                    "lw": 0.5,
                    "alpha": 0.85,
                    "pad": 0.15,
                    "boxstyle": "square",
                },
                zorder=2,
            )
    for q in states:
        info = infos[q]
        x, y = positions[q]
        coll = ax.scatter(
            [x],
            [y],
            s=(2 * node_pt) ** 2 / 1.6,
            c=_tilt_colour(info.tilt_rad, fallen),
            edgecolors="k",
            linewidths=2.4 if q == initial else 0.9,
            zorder=3,
        )
        coll.set_gid(f"state-q{q}")
        ax.annotate(f"q{q}", (x, y), ha="center", va="center", fontsize=8, weight="bold", zorder=4)
        below = info.description
        if q in loops:
            below += f"  ↺{loops[q]:.2f}"
        if kind == "moore":
            below = _entry_text(info) + "\n" + below
        ax.annotate(
            below,
            (x, y),
            xytext=(0, -node_pt - 3),
            textcoords="offset points",
            ha="center",
            va="top",
            fontsize=6,
            zorder=4,
        )
    xs = [p[0] for p in positions.values()]
    ys = [p[1] for p in positions.values()]
    if xs:
        padx = max((max(xs) - min(xs)) * 0.08, 0.5)
        pady = max((max(ys) - min(ys)) * 0.12, 0.3)
        ax.set_xlim(min(xs) - padx, max(xs) + padx)
        ax.set_ylim(min(ys) - pady, max(ys) + pady)
    if engine == "graphviz":
        ranks = _time_ranks(infos, states)
        cols: dict[int, list[float]] = collections.defaultdict(list)
        for q in states:
            cols[ranks[q]].append(positions[q][0])
        ticks = sorted((float(np.mean(v)), r) for r, v in cols.items())
        span = max(
            (
                i.mean_time_s / max(i.mean_time_fraction, 1e-9)
                for i in infos
                if i.frames and i.mean_time_fraction > 0
            ),
            default=1.0,
        )
        ax.set_xticks([t for t, _ in ticks])
        ax.set_xticklabels(
            [f"{r * span / _TIME_RANKS:.1f}-{(r + 1) * span / _TIME_RANKS:.1f}" for _, r in ticks],
            fontsize=7,
        )
        ax.set_yticks([])
        ax.set_xlabel("typical time of visit (s), one Graphviz rank per interval")
        ax.set_ylabel("Graphviz dot layout within a rank (no unit)")
    else:
        ax.set_xlabel("typical time of visit (s)")
        ax.set_ylabel("mean tilt θ of the state's frames (rad; moved apart where nodes overlap)")
        ax.grid(alpha=0.2)
    reading = (
        "Moore: outputs on entry above each state, [input symbols] p on the edges"
        if kind == "moore"
        else "Mealy: output: input symbols on the edges"
    )
    left_out = n_states - n
    ax.set_title(
        f"{n} of {n_states} states"
        + (f" (the most visited; {left_out} left out)" if left_out else "")
        + f" — {reading}; edge width ~ p(q' | leaving q), dashed < {RARE:g}; ↺ p(q|q); "
        "thick ring = resting state",
        fontsize=8.5,
    )
    from matplotlib.colors import TwoSlopeNorm  # lazy: matplotlib is heavy

    sm = plt.cm.ScalarMappable(
        cmap="coolwarm", norm=TwoSlopeNorm(vcenter=0.0, vmin=-0.6, vmax=max(fallen, 0.1))
    )
    fig.colorbar(sm, ax=ax, fraction=0.03, pad=0.01, label="state tilt θ (rad)")
    fig.tight_layout()
    record = save_figure(fig, png)
    save_figure(fig, svg, fmt="svg")
    plt.close(fig)
    return record
