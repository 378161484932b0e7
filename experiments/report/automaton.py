"""Drawing the automaton without Graphviz (there is no ``dot`` binary on the target machines).

:func:`draw_machine`: states as circles on a ring in breadth-first order from the resting pose's
state, arrows labelled with the inputs / outputs they carry. A machine with more than
``report.max_drawn_states`` states (or more than 4x as many arrows) gets a summary picture
instead (:func:`draw_machine_summary`): its states' model vectors as polyflap poses, and the
graph of its most visited states. If ``dot`` is on PATH, machine.svg is rendered from machine.dot.
"""

from __future__ import annotations

import collections
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments import _io
from experiments.config import EventsConfig
from experiments.report.figures import pyplot

__all__ = ["draw_machine", "draw_machine_summary", "edge_counts", "machine_edges", "render_svg"]


def _label(y: int) -> str:
    v = mp.LABELS[int(y)]
    return f"{v:+g}" if v else "0"


def machine_edges(machine: cx.Machine) -> dict[tuple[int, int], dict[int, list[int]]]:
    """{(q, q'): {y: sorted inputs x}} over the machine's observed transitions."""
    t = machine.transitions
    edges: dict[tuple[int, int], dict[int, set[int]]] = collections.defaultdict(
        lambda: collections.defaultdict(set)
    )
    for q, x, y, q2, n in zip(t.q, t.x, t.y, t.next_q, t.count, strict=True):
        if n > 0:
            edges[(int(q), int(q2))][int(y)].add(int(x))
    return {k: {y: sorted(xs) for y, xs in v.items()} for k, v in edges.items()}


def edge_counts(machine: cx.Machine) -> dict[tuple[int, int], int]:
    """{(q, q'): number of events} over the machine's observed transitions."""
    t = machine.transitions
    out: dict[tuple[int, int], int] = collections.Counter()
    for q, q2, n in zip(t.q, t.next_q, t.count, strict=True):
        out[(int(q), int(q2))] += int(n)
    return dict(out)


def _inputs_text(xs: list[int]) -> str:
    if len(xs) <= 3:
        return ",".join(map(str, xs))
    return f"{xs[0]}..{xs[-1]} ({len(xs)})"


def _layout(states: list[int], edges: dict, initial: int) -> dict[int, tuple[float, float]]:
    """States on a circle in breadth-first order from `initial` (at the top), clockwise.

    Unreachable states follow in index order. Radius grows with the number of states so that
    neighbouring circles and their labels do not overlap.
    """
    succ = collections.defaultdict(set)
    for q, q2 in edges:
        if q != q2:
            succ[q].add(q2)
    order: list[int] = []
    seen = set()
    frontier = [initial] if initial in states else []
    seen.update(frontier)
    while frontier:
        order.extend(frontier)
        nxt = []
        for q in frontier:
            for q2 in sorted(succ[q]):
                if q2 not in seen and q2 in states:
                    seen.add(q2)
                    nxt.append(q2)
        frontier = nxt
    order += [q for q in states if q not in seen]
    n = len(order)
    if n == 1:
        return {order[0]: (0.0, 0.0)}
    radius = max(1.6, 0.62 * n / math.pi * 1.9)
    return {
        q: (radius * math.sin(2 * math.pi * i / n), radius * math.cos(2 * math.pi * i / n))
        for i, q in enumerate(order)
    }


def draw_machine(
    machine: cx.Machine,
    path: Path,
    *,
    initial: int = 0,
    states: list[int] | None = None,
    title: str = "",
    dpi: int = 110,
    counts_only: bool = False,
) -> None:
    """Draw the automaton (or the sub-graph of `states`) as a picture (PNG).

    States are circles on a ring, in breadth-first order from `initial` (the state of the resting
    polyflap, shaded, at the top). Moore reading (seed paper, Fig. 2): each circle lists the
    outputs with which the state is entered. Each arrow q -> q' is labelled with one line per
    output y: "y: inputs" (the input symbols whose transition from q emits y and reaches q'; long
    lists shown as first..last (count)); self-loops point away from the ring's centre.
    counts_only: label arrows with their number of events instead (for summary pictures).
    """
    plt = pyplot()
    from matplotlib.patches import Circle, FancyArrowPatch  # lazy: matplotlib is heavy

    all_edges = machine_edges(machine)
    counts = edge_counts(machine)
    states = sorted(states if states is not None else range(int(machine.n_states)))
    sset = set(states)
    edges = {k: v for k, v in all_edges.items() if k[0] in sset and k[1] in sset}
    pos = _layout(states, edges, initial)
    entered: dict[int, set[int]] = collections.defaultdict(set)
    for (_, q2), by_y in edges.items():
        entered[q2].update(by_y)
    extent = max((math.hypot(*p) for p in pos.values()), default=0.0) + 1.6
    size = min(4.0 + 1.5 * extent, 20.0)
    fig, ax = plt.subplots(figsize=(size, size), dpi=dpi)
    r = 0.34
    arrow = {"arrowstyle": "-|>", "mutation_scale": 11, "lw": 0.9, "color": "#555555"}
    label = {
        "fontsize": 6.5,
        "color": "#222222",
        "ha": "center",
        "va": "center",
        "bbox": {"fc": "white", "ec": "none", "alpha": 0.75, "pad": 0.4},
    }
    for q in states:
        x, y = pos[q]
        ax.add_patch(
            Circle((x, y), r, fc="#c9dcf5" if q == initial else "#eef2f8", ec="k", lw=1.2, zorder=3)
        )
        outs = ",".join(_label(v) for v in sorted(entered.get(q, ())))
        ax.text(x, y + 0.07, f"q{q}", ha="center", va="center", fontsize=9, weight="bold", zorder=4)
        ax.text(x, y - 0.13, outs, ha="center", va="center", fontsize=6, zorder=4)
    for (q, q2), by_y in sorted(edges.items()):
        text = "\n".join(f"{_label(y)}: {_inputs_text(xs)}" for y, xs in sorted(by_y.items()))
        if counts_only:
            text = f"n={counts.get((q, q2), 0)}"
        (x1, y1), (x2, y2) = pos[q], pos[q2]
        if q == q2:
            norm = math.hypot(x1, y1)
            ux, uy = (x1 / norm, y1 / norm) if norm > 1e-9 else (0.0, 1.0)
            px, py = -uy, ux
            a = (x1 + ux * r * 0.8 + px * 0.14, y1 + uy * r * 0.8 + py * 0.14)
            b = (x1 + ux * r * 0.8 - px * 0.14, y1 + uy * r * 0.8 - py * 0.14)
            ax.add_patch(FancyArrowPatch(a, b, connectionstyle="arc3,rad=-2.0", **arrow))
            ax.text(x1 + ux * (r + 0.55), y1 + uy * (r + 0.55), text, **label)
            continue
        dx, dy = x2 - x1, y2 - y1
        d = math.hypot(dx, dy)
        ux, uy = dx / d, dy / d
        rad = 0.18
        a = (x1 + ux * r, y1 + uy * r)
        b = (x2 - ux * r, y2 - uy * r)
        ax.add_patch(FancyArrowPatch(a, b, connectionstyle=f"arc3,rad={rad}", **arrow))
        # midpoint of matplotlib's arc3 Bezier: halfway to its control point
        mx = (a[0] + b[0]) / 2 + 0.5 * rad * (b[1] - a[1])
        my = (a[1] + b[1]) / 2 - 0.5 * rad * (b[0] - a[0])
        ax.text(mx, my, text, **label)
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title(
        title
        or f"extracted machine: {len(states)} states (in circles: outputs on entry; "
        "arrows: output: input symbols)",
        fontsize=10,
    )
    fig.tight_layout()
    _io.write_with(path, lambda p: fig.savefig(p, format="png"))
    plt.close(fig)


def _unit(component: str) -> str:
    """The unit of a named state component, from the dataset's column table."""
    array, col = mp.COMPONENTS.get(component, ("", None))
    if array in mp.COLUMNS and col is not None:
        return mp.COLUMNS[array][1][col]
    return "rad" if component == "flap.tilt" else "?"


def draw_machine_summary(
    machine: cx.Machine, events: EventsConfig, path: Path, *, initial: int = 0, dpi: int = 110
) -> None:
    """Legible picture of a big machine: its states' model vectors as polyflap poses.

    Left: each state's model vectors (raw units through the machine's normaliser: m, rad, ...) in
    the first two chosen state components; right: the next two (e.g. tilt angles), marker size ~
    events leaving the state. The graph of the most visited states is drawn separately (machine_top.png).
    """
    plt = pyplot()
    comps = list(events.components)
    t = machine.transitions
    visits = np.bincount(
        np.asarray(t.q, dtype=np.int64),
        weights=np.asarray(t.count, np.float64),
        minlength=int(machine.n_states),
    )
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), dpi=dpi)
    pairs = [(0, 1), (2, 3) if len(comps) >= 4 else (0, min(1, len(comps) - 1))]
    if len(comps) >= 6:
        pairs[1] = (3, 4)
    cmap = plt.get_cmap("tab20")
    for ax, (i, j) in zip(axes, pairs, strict=True):
        for q in range(int(machine.n_states)):
            v = np.asarray(machine.model_vectors(q), dtype=np.float64).reshape(-1, len(comps))
            if v.size == 0:
                continue
            size = 8 + 60 * math.sqrt(visits[q] / max(visits.max(), 1.0))
            ax.scatter(v[:, i], v[:, j], s=size, color=cmap(q % 20), alpha=0.7, lw=0)
        ax.set_xlabel(f"{comps[i]} ({_unit(comps[i])})")
        ax.set_ylabel(f"{comps[j]} ({_unit(comps[j])})")
        ax.grid(alpha=0.3)
    fig.suptitle(
        f"{int(machine.n_states)} states: model vectors as polyflap poses "
        "(colour = state, size ~ events leaving it)",
        fontsize=10,
    )
    fig.tight_layout()
    _io.write_with(path, lambda p: fig.savefig(p, format="png"))
    plt.close(fig)


def render_svg(dot_path: Path) -> Path | None:
    exe = shutil.which("dot")
    if exe is None:
        return None
    svg = dot_path.with_suffix(".svg")
    try:
        _io.write_with(
            svg,
            lambda p: subprocess.run(
                [exe, "-Tsvg", str(dot_path), "-o", str(p)],
                check=True,
                timeout=120,
                capture_output=True,
            ),
        )
    except (subprocess.SubprocessError, OSError):
        return None
    return svg
