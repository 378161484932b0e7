"""The automaton drawn so that a push reads left to right.

Edges are aggregated per state pair, ``p(q' | q) = Σ_{x,y} n(q, x, y, q') / Σ n(q, ·)``
(cryssmex.md §2). The polyflap is sampled every 0.1 s, so most events stay in their state and
p(q'|q) of every other edge is small; an edge is therefore drawn by where the push goes when it
leaves q, ``p(q' | q, q' != q)`` (width and opacity grow with it), and the self-loop's p(q|q) is
written beside the state (↺). States carry their description (``experiments.report.states``)
and are coloured by their tilt θ; outputs are written by name (``mp.LABEL_NAMES``), input
symbols by their parts ("low t 4-9", :func:`symbols_text`; the callers that pass no writer get
the codes' runs). Two readings, ``[report] automaton``:

* ``"moore"`` (the seed paper's Fig. 2): each state shows the outputs with which it is entered,
  each edge a box of the input symbols that take it;
* ``"mealy"``: each edge shows "output: input symbols".

A picture of up to ``_FADED_UP_TO`` states draws every edge (rare ones, below ``RARE``, thin,
dashed and faded). A bigger one draws of each state only its main leaving edges
(:func:`main_edges`) and labels only the strong, often seen ones with their share (and, Mealy,
the commonest output): drawn all with their symbols, a machine of a few dozen states is a
wall of crossing lines and text. ``machine.dot`` (every edge between the drawn states, with the
descriptions and symbols as tooltips) is always written.

Layout: columns by the time a push typically first enters a state (left to right, so a push
reads left to right); within a column the order Graphviz ``dot`` gives when it is on PATH
(``[report] layout = "auto"``), else (or ``"dynamics"``) the project's own order: by mean tilt θ,
then sorted next to the states each links to (:func:`dynamics_positions`).
"""

from __future__ import annotations

import collections
import dataclasses
import math
import shutil
import subprocess
import textwrap
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.report.figures import Figure, pyplot, save_figure
from experiments.report.states import StateInfo, label_key, visit_order
from mjx_polyflap._config import ANGLE_MAX, ANGLE_MIN
from mjx_polyflap._labels import advance_bins, contact_phase_radix, input_radices

__all__ = [
    "EDGE_SHARE",
    "MAIN_EDGES",
    "MAIN_SHARE",
    "RARE",
    "Edge",
    "automaton_dot",
    "draw_automaton",
    "drawn_states",
    "dynamics_positions",
    "graphviz_grid",
    "graphviz_positions",
    "machine_edges",
    "main_edges",
    "symbols_key",
    "symbols_text",
]

# What an edge q -> q' between distinct states is drawn by (width, opacity) and labelled with:
# the share of the events leaving q that go to q' (Edge.leave; the self-loop's p(q|q) is ↺).
EDGE_SHARE = "p(q′ | leaving q)"
# An edge that takes less than this share of the events leaving its state is "rare": thin,
# dashed, faded, and left out of Graphviz's ranking so that it does not bend the left-to-right
# reading. Measured on the paper run's machine (seed 0, 32 states): 89 of its 272 edges between
# distinct states are rare, 80 of them seen once or twice, none more than 3 times.
RARE = 0.05
# Edges taking at least this share are labelled with their symbols (the others keep only their
# width: labelled all, the paper machine's picture was a wall of text).
LABELLED = 0.2
LABELLED_BIG = 0.5  # the same for pictures of more than _FADED_UP_TO states
_TIME_RANKS = 8  # Graphviz ranks: the typical time of first entry cut into this many columns
_FADED_UP_TO = 12  # drawn states up to which rare edges are drawn faded (beyond: left out)


def drawn_in_full(n_drawn: int) -> bool:
    """Whether a picture of ``n_drawn`` states draws every edge with its input symbols (else
    each state's main edges with short labels: :func:`main_edges`)."""
    return n_drawn <= _FADED_UP_TO


# Pictures of more than _FADED_UP_TO states draw of each state's leaving edges only its main
# ones: at most MAIN_EDGES, each taking at least MAIN_SHARE of the events leaving the state (the
# strongest always); labels only on edges of at least LABELLED_BIG seen LABEL_COUNT times or more.
MAIN_EDGES = 2
MAIN_SHARE = 0.2
LABEL_COUNT = 5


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
    """The ``limit`` most visited states (the initial state, the commonest start state, always
    among them), sorted by id."""
    top = visit_order(infos)[:limit]
    if initial not in top and top:
        top = [initial, *top[:-1]]
    return sorted(top)


def _label(y: int) -> str:
    """An output's name (``mp.LABEL_NAMES``): "tilts over", not its code +1."""
    return mp.LABEL_NAMES[int(y)]


def _runs(xs: Sequence[int]) -> list[tuple[int, int]]:
    """Sorted integers as runs (first, last): 3,4,5,9 -> [(3, 5), (9, 9)]."""
    runs: list[tuple[int, int]] = []
    for x in xs:
        if runs and x == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], x)
        else:
            runs.append((x, x))
    return runs


def _runs_text(runs: Sequence[tuple[int, int]], n: int, run=None) -> str:
    """Runs written by ``run(first, last)`` (default "3-5", "9") and joined by commas; more than
    4 keep their first 3 and the count ``n`` of what they hold."""
    run = run or (lambda a, b: str(a) if a == b else f"{a}-{b}")
    texts = [run(a, b) for a, b in runs]
    return ",".join(texts[:3]) + f",… ({n})" if len(texts) > 4 else ",".join(texts)


def _inputs_text(xs: Sequence[int]) -> str:
    """Input symbols as runs of their codes: 3,4,5,9 -> "3-5,9"; long lists keep their first runs
    and a count."""
    return _runs_text(_runs(xs), len(xs))


def symbols_text(
    encoding: mp.EncodingConfig, push: mp.PushConfig
) -> Callable[[Sequence[int]], str]:
    """Input symbols written by their parts (``mp.decode_inputs``), e.g. "low t 4-9; high t 2-5":
    the symbols sharing every part but the clock in one group, the clock (time step, contact
    phase; without either, the last part) as runs. Time steps 1-based ("t 1-5": x_1..x_5), the
    contact phase as advance bins ("phase 30-33") and settling steps ("settle 1-3", 1-based),
    angles in degrees, start positions as "pos 4" (0..17, as docs/scenario.md numbers them).
    More than 4 groups keep their first 3 and the count of symbols."""
    bins, width = advance_bins(encoding, push), encoding.angle_bin_deg

    def span(a: int, b: int, unit: str = "") -> str:
        return f"{a}{unit}" if a == b else f"{a}-{b}{unit}"

    def runs(digits: Sequence[int], run=span) -> str:
        return _runs_text(_runs(sorted(digits)), len(digits), run)

    def angle(a: int, b: int) -> str:
        if encoding.angle == "exact":
            return span(ANGLE_MIN + a, ANGLE_MIN + b, "°")
        return span(ANGLE_MIN + a * width, min(ANGLE_MIN + (b + 1) * width - 1, ANGLE_MAX), "°")

    def speed(a: int, b: int) -> str:
        names = mp.SPEED_NAMES
        return names[a] if a == b else f"{names[a]}-{names[b]}"

    def phase(digits: Sequence[int]) -> str:
        moving = [d for d in digits if d < bins]
        settling = [d - bins + 1 for d in digits if d >= bins]
        texts = [f"phase {runs(moving)}"] if moving else []
        return ", ".join(texts + ([f"settle {runs(settling)}"] if settling else []))

    write = {
        "position": lambda ds: "pos " + runs(ds),
        "speed": lambda ds: runs(ds, speed),
        "angle": lambda ds: runs(ds, angle),
        "contact_phase": phase,
        "time_step": lambda ds: "t " + runs(ds, lambda a, b: span(a + 1, b + 1)),
    }

    def text(xs: Sequence[int]) -> str:
        parts = mp.decode_inputs(np.asarray(xs, dtype=np.int64), encoding, push)
        if not parts or not len(xs):
            return _inputs_text(xs)
        clocks = [n for n in parts if n in ("contact_phase", "time_step")] or list(parts)[-1:]
        keys = [n for n in parts if n not in clocks]
        groups: dict[tuple[int, ...], list[int]] = collections.defaultdict(list)
        for k in range(len(xs)):
            groups[tuple(int(parts[n][k]) for n in keys)].append(k)
        texts = [
            " ".join(
                [write[n]([d]) for n, d in zip(keys, key, strict=True)]
                + [write[n](sorted(set(parts[n][ks].tolist()))) for n in clocks]
            )
            for key, ks in sorted(groups.items())
        ]
        return "; ".join(texts[:3]) + f"; … ({len(xs)})" if len(texts) > 4 else "; ".join(texts)

    return text


def symbols_key(encoding: mp.EncodingConfig, push: mp.PushConfig) -> str:
    """What each part :func:`symbols_text` writes stands for, most significant first."""
    n_settle = contact_phase_radix(encoding, push) - advance_bins(encoding, push)
    texts = {
        "position": '"pos 4" the start position (0..17)',
        "speed": f"the speed ({', '.join(mp.SPEED_NAMES)})",
        "angle": '"90°" the push angle'
        if encoding.angle == "exact"
        else f'"{ANGLE_MIN}-{ANGLE_MIN + encoding.angle_bin_deg - 1}°" a bin of the push angle',
        "contact_phase": f'"phase 30-33" the contact phase, bins of {encoding.contact_bin_mm} mm '
        f"of the push's advance past its first touch (bin 0 from {-push.distance * 1e3:g} mm), "
        f'"settle 1-{n_settle}" the settling steps after the motion',
        "time_step": '"t 4-9" the time steps x_4..x_9 (t counted from 1)',
    }
    return "; ".join(texts[n] for n, _ in input_radices(encoding, push))


def _entry_text(info: StateInfo) -> str:
    """The outputs a state is entered with, by name and share, the two commonest (Moore)."""
    outs = sorted(info.entry_outputs.items(), key=lambda kv: (-kv[1], kv[0]))
    if not outs:
        return "entered: –"
    names = {label_key(y): _label(y) for y in range(len(mp.LABELS))}
    total = sum(n for _, n in outs)
    more = f" and {len(outs) - 2} more" if len(outs) > 2 else ""
    return "entered: " + ", ".join(f"{names[k]} {n / total:.0%}" for k, n in outs[:2]) + more


def _edge_text(
    e: Edge,
    kind: str,
    short: bool = False,
    inputs_text: Callable[[Sequence[int]], str] = _inputs_text,
) -> str:
    """An edge's label: its input symbols (Moore) or "output: input symbols" (Mealy), written by
    ``inputs_text``, and its share; ``short``: the share alone, after the commonest output's name
    for Mealy (the symbols of a big machine's edges are in machine.dot's tooltips)."""
    w = e.prob if e.q == e.q2 else e.leave
    if short:
        if kind == "moore":
            return f"{w:.2f}"
        y = max(e.by_output, key=lambda y: (len(e.by_output[y]), -y))
        return f"{_label(y)} {w:.2f}"
    if kind == "moore":
        return f"[{inputs_text(e.inputs)}] {w:.2f}"
    lines = [f"{_label(y)}: {inputs_text(xs)}" for y, xs in e.by_output.items()]
    return "\n".join(lines) + f"\np {w:.2f}"


def main_edges(edges: Sequence[Edge], states: Sequence[int]) -> list[Edge]:
    """The edges between ``states`` that a picture of more than ``_FADED_UP_TO`` states draws:
    of each state's leaving edges the ``MAIN_EDGES`` strongest taking at least ``MAIN_SHARE``
    (the strongest always), so the paths the pushes take are not hidden under the rare ones."""
    sset = set(states)
    by_q: dict[int, list[Edge]] = collections.defaultdict(list)
    for e in edges:
        if e.q in sset and e.q2 in sset and e.q != e.q2:
            by_q[e.q].append(e)
    kept = []
    for q in sorted(by_q):
        out = sorted(by_q[q], key=lambda e: (-e.leave, e.q2))
        kept += [e for k, e in enumerate(out[:MAIN_EDGES]) if k == 0 or e.leave >= MAIN_SHARE]
    return sorted(kept, key=lambda e: (e.q, e.q2))


def _tilt_colour(theta: float, fallen: float) -> str:
    """Hex colour of a tilt θ (rad): blue tipped back, white upright, red fallen over."""
    from matplotlib import colormaps
    from matplotlib.colors import TwoSlopeNorm, to_hex

    norm = TwoSlopeNorm(vcenter=0.0, vmin=-0.6, vmax=max(fallen, 0.1))
    return to_hex(colormaps["coolwarm"](norm(float(np.clip(theta, -0.6, fallen)))))


def _time_ranks(infos: Sequence[StateInfo], states: Sequence[int]) -> dict[int, int]:
    """Graphviz rank (column) of each state: the states sorted by typical time of first entry and cut
    into ``_TIME_RANKS`` columns of (nearly) equal size, so every column is used (the means
    crowd into the middle of a push: equal time bins left most columns empty)."""
    order = sorted(states, key=lambda q: (infos[q].first_time_s if infos[q].frames else 1e9, q))
    n_ranks = max(min(_TIME_RANKS, math.ceil(len(order) / 3)), 1)
    return {q: k * n_ranks // max(len(order), 1) for k, q in enumerate(order)}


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
    inputs_text: Callable[[Sequence[int]], str] = _inputs_text,
) -> str:
    """Graphviz text of the drawn states: ranks by time of first entry (left to right), nodes with
    description and (Moore) outputs on entry, edges weighted and labelled by p(q' | leaving q)
    (the self-loop by p(q|q)) with rare ones faded and left out of the ranking
    (``constraint=false``); every edge's input symbols (``inputs_text``) in its tooltip."""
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
    for r in sorted(set(ranks.values())):
        members = [f"q{q}" for q in states if ranks[q] == r]
        if members:
            lines.append(f"  {{ rank=same; {'; '.join(members)}; }}")
    for q in states:
        info = infos[q]
        label = f"q{q}\n{info.description}\n→ {info.leads_to}"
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
            f"q{e.q}), {e.count} events; input symbols {inputs_text(e.inputs)}",
        }
        if w < RARE:
            attrs["style"] = "dashed"
            attrs["constraint"] = "false"
        if w >= LABELLED:
            attrs["label"] = _edge_text(e, kind, inputs_text=inputs_text)
        lines.append(
            f"  q{e.q} -> q{e.q2} [{', '.join(f'{k}={_dot_quote(v)}' for k, v in attrs.items())}];"
        )
    lines.append("}")
    return "\n".join(lines) + "\n"


def graphviz_positions(dot_text: str) -> dict[int, tuple[float, float]] | None:
    """Node centres (inches, origin bottom left) of Graphviz ``dot``'s layout of ``dot_text``,
    or None without ``dot`` on PATH (or when it fails)."""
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


def _grid(infos: Sequence[StateInfo], states: Sequence[int], key) -> dict[int, tuple[float, float]]:
    """Columns = :func:`_time_ranks` (time of first entry, left to right); within a column the
    states in ``key`` order, top to bottom, evenly spaced and centred (x = column, y = slot)."""
    ranks = _time_ranks(infos, states)
    cols: dict[int, list[int]] = collections.defaultdict(list)
    for q in states:
        cols[ranks[q]].append(q)
    pos = {}
    for r, qs in cols.items():
        qs.sort(key=key)
        for k, q in enumerate(qs):
            pos[q] = (float(r), (len(qs) - 1) / 2.0 - k)
    return pos


def graphviz_grid(
    infos: Sequence[StateInfo], states: Sequence[int], dot_pos: dict[int, tuple[float, float]]
) -> dict[int, tuple[float, float]]:
    """The Graphviz layout on the time grid: each column's states in the order dot gave them
    (its crossing minimisation). dot's own coordinates of the 32-state paper machine made a
    picture twice as tall as wide (it routes 272 edges between 8 ranks through virtual
    nodes); its order within the ranks is what it adds."""
    return _grid(infos, states, lambda q: (-dot_pos[q][1], q))


def dynamics_positions(
    infos: Sequence[StateInfo], states: Sequence[int], edges: Sequence[Edge] | None = None
) -> dict[int, tuple[float, float]]:
    """The project's layout on the time grid: each column's states by mean tilt θ, the most
    tilted over at the top (placed at their (time, θ) the nodes of the paper machine, nearly
    all upright, piled onto each other). With ``edges``: from that order, each column is then
    sorted by the mean height of its states' neighbours over the drawn edges (the barycentre
    heuristic of layered drawing, sweeps left to right and back), so few edges cross."""
    pos = _grid(infos, states, lambda q: (-infos[q].mean_tilt_rad, q))
    if not edges:
        return pos
    drawn = edges if drawn_in_full(len(states)) else main_edges(edges, states)
    sset = set(states)
    nbrs: dict[int, list[tuple[int, float]]] = collections.defaultdict(list)
    for e in drawn:
        if e.q != e.q2 and e.q in sset and e.q2 in sset:
            nbrs[e.q].append((e.q2, e.leave))
            nbrs[e.q2].append((e.q, e.leave))
    cols: dict[float, list[int]] = collections.defaultdict(list)
    for q in states:
        cols[pos[q][0]].append(q)
    xs = sorted(cols)
    for sweep in range(8):
        for x in xs if sweep % 2 == 0 else xs[::-1]:
            qs = cols[x]

            def centre(q, x=x):
                ws = [(pos[r][1], w) for r, w in nbrs[q] if pos[r][0] != x]
                total = sum(w for _, w in ws)
                return sum(y * w for y, w in ws) / total if total else pos[q][1]

            qs.sort(key=lambda q: (-centre(q), -pos[q][1], q))
            for k, q in enumerate(qs):
                pos[q] = (x, (len(qs) - 1) / 2.0 - k)
    return pos


_NODE_TEXT_PT = 6.5  # font size of the text under a state
_LABEL_AT = 0.4  # where along an edge (0 source, 1 target) its label sits


def _below_text(info: StateInfo, kind: str, loop: float | None) -> str:
    """The lines under a state: (Moore) the outputs it is entered with, one a line; its
    description, the outcome its pushes lead to and its self-loop's p(q|q)."""
    text = f"{info.description}\n→ {info.leads_to}" + (f"  ↺{loop:.2f}" if loop is not None else "")
    if kind != "moore":
        return text
    entry = _entry_text(info).replace(": ", ":\n", 1).replace(", ", "\n")
    return entry + "\n" + text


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
    inputs_text: Callable[[Sequence[int]], str] = _inputs_text,
) -> Figure:
    """machine.png and machine.svg (the same drawing; each state a ``<g id="state-q<k>">`` in
    the SVG, for the HTML report's hover; edge symbols written by ``inputs_text``); returns the
    PNG's Figure record."""
    plt = pyplot()
    n = len(states)
    sset = set(states)
    width = min(7.0 + 0.32 * n, 20.0)
    height = min(4.8 + 0.2 * n, 13.0)
    fig, ax = plt.subplots(figsize=(width, height), dpi=dpi)
    node_pt = 24.0 if n <= 12 else 17.0  # marker radius in points
    shown = [e for e in edges if e.q in sset and e.q2 in sset]
    loops = {e.q: e.prob for e in shown if e.q == e.q2}
    big = not drawn_in_full(n)
    # Big machines: only each state's main edges (main_edges; all are in machine.dot); drawn
    # faded, the 272 edges of the 32-state paper machine hid the paths the pushes take.
    drawn_edges = main_edges(edges, states) if big else [e for e in shown if e.q != e.q2]
    hidden = len([e for e in shown if e.q != e.q2]) - len(drawn_edges)
    xs = [p[0] for p in positions.values()]
    ys = [p[1] for p in positions.values()]
    below = {q: _below_text(infos[q], kind, loops.get(q)) for q in states}
    if xs:
        padx = max((max(xs) - min(xs)) * 0.08, 0.5)
        pady = max((max(ys) - min(ys)) * 0.12, 0.3)
        # room under the lowest states for their text: its share of the axes' height in points
        lines = max((t.count("\n") + 1 for t in below.values()), default=0)
        share = min((node_pt + 6 + 1.25 * _NODE_TEXT_PT * lines) / (72 * height * 0.8), 0.45)
        span = max(ys) - min(ys) + pady
        ax.set_xlim(min(xs) - padx, max(xs) + padx)
        ax.set_ylim(min(ys) - max(pady, share * span / (1 - share)), max(ys) + pady)
    to_px, to_data = ax.transData.transform, ax.transData.inverted().transform
    label_from = LABELLED_BIG if big else LABELLED
    for e in sorted(drawn_edges, key=lambda e: e.leave):  # heavy on top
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
        if e.leave >= label_from and (not big or e.count >= LABEL_COUNT):
            # a point of matplotlib's arc3 curve (a quadratic Bézier, control point rad x the
            # normal from the middle), nearer the source, so the labels of q -> q' and q' -> q
            # part (pixels)
            a_, b_ = np.asarray(to_px(p1)), np.asarray(to_px(p2))
            d = b_ - a_
            c = (a_ + b_) / 2 + 0.18 * np.array([d[1], -d[0]])
            t = _LABEL_AT
            mx, my = to_data((1 - t) ** 2 * a_ + 2 * t * (1 - t) * c + t**2 * b_)
            ax.annotate(
                # a group of symbols a line: one line of several groups ran over the states
                _edge_text(e, kind, short=big, inputs_text=inputs_text).replace("; ", ";\n"),
                (mx, my),
                fontsize=6.5 if big else 7,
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
        ax.annotate(
            below[q],
            (x, y),
            xytext=(0, -node_pt - 3),
            textcoords="offset points",
            ha="center",
            va="top",
            fontsize=_NODE_TEXT_PT,
            bbox={"fc": "white", "ec": "none", "alpha": 0.7, "pad": 0.1},
            zorder=4,
        )
    ranks = _time_ranks(infos, states)
    cols: dict[int, list[int]] = collections.defaultdict(list)
    for q in states:
        cols[ranks[q]].append(q)
    ticks = sorted(
        (
            positions[qs[0]][0],
            min(infos[q].first_time_s for q in qs),
            max(infos[q].first_time_s for q in qs),
        )
        for qs in cols.values()
    )
    ax.set_xticks([t for t, _, _ in ticks])
    ax.set_xticklabels([f"{a:.1f}-{b:.1f}" for _, a, b in ticks], fontsize=7)
    ax.set_yticks([])
    ax.set_xlabel("time a push typically enters the state (s), one column per interval")
    if engine == "graphviz":
        order = "Graphviz dot's"
    elif positions == dynamics_positions(infos, states):
        order = "by mean tilt θ, most tilted over on top"
    else:
        order = "by mean tilt θ, then next to the states it links to"
    ax.set_ylabel(f"order in a column: {order}", fontsize=8)
    on_edges = (
        f"p on the edges of ≥ {LABELLED_BIG:g} seen ≥ {LABEL_COUNT} times"
        if big
        else "[input symbols] p on the edges"
    )
    reading = (
        f"Moore: the outputs each state is entered with under it, {on_edges}"
        if kind == "moore"
        else (
            f"Mealy: the commonest output and p on the edges of ≥ {LABELLED_BIG:g} seen "
            f"≥ {LABEL_COUNT} times"
            if big
            else "Mealy: output: input symbols on the edges"
        )
    )
    left_out = n_states - n
    head = (
        f"{n} of {n_states} states"
        + (f" (the most visited; {left_out} left out)" if left_out else "")
        + (
            f"; of each state's leaving edges the {MAIN_EDGES} strongest taking ≥ {MAIN_SHARE:g} "
            f"({hidden} weaker ones left out, all in machine.dot)"
            if big
            else ""
        )
    )
    # no line break inside the definition (textwrap breaks at ASCII spaces only)
    share = EDGE_SHARE.replace(" ", "\u00a0")
    legend = (
        f"{reading}; p on an edge q → q′ and its width = {share}"
        + ("" if big else f", dashed < {RARE:g}")
        + "; ↺ p(q|q); thick ring = the commonest start state"
    )
    title = ax.set_title("", fontsize=8.5)
    from matplotlib.colors import TwoSlopeNorm  # lazy: matplotlib is heavy

    sm = plt.cm.ScalarMappable(
        cmap="coolwarm", norm=TwoSlopeNorm(vcenter=0.0, vmin=-0.6, vmax=max(fallen, 0.1))
    )
    fig.colorbar(sm, ax=ax, fraction=0.03, pad=0.01, label="state tilt θ (rad)")
    # the title wrapped to the canvas: lines of a few characters fewer until it fits
    chars, canvas = int(width * 72 / (8.5 * 0.5)), fig.bbox
    while True:
        title.set_text("\n".join(textwrap.wrap(head, chars) + textwrap.wrap(legend, chars)))
        fig.tight_layout()
        box = title.get_window_extent(fig.canvas.get_renderer())
        if chars <= 30 or (canvas.x0 <= box.x0 and box.x1 <= canvas.x1 and box.y1 <= canvas.y1):
            break
        chars = int(chars * 0.9)
    record = save_figure(fig, png)
    save_figure(fig, svg, fmt="svg")
    plt.close(fig)
    return record
