"""The report stage: summary.json, report.md, figures, machine.dot.

Figures are drawn with matplotlib (Agg, no display): the per-iteration |Q| / remaining entropy
plot, the outcome of every push on the action grid (start position x angle, one panel per speed),
a rendered scene frame (mjx_polyflap.render_frame), and the automaton. There is no Graphviz
binary on the target machines, so the automaton is drawn here (:func:`draw_machine`): states as
circles layered by breadth-first distance from the resting pose's state, arrows labelled with the
inputs / outputs they carry. A machine with more than ``report.max_drawn_states`` states (or more
than 4x as many arrows) gets a
summary picture instead (:func:`draw_machine_summary`): its states' model vectors as polyflap
poses, and the graph of its most visited states. If ``dot`` is on PATH, machine.svg is rendered
from machine.dot too.
"""

from __future__ import annotations

import collections
import importlib.metadata
import math
import platform
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np

import mjx_polyflap as mp
from experiments import _io
from experiments.config import ExperimentConfig, config_to_dict

__all__ = [
    "PAPER",
    "draw_machine",
    "draw_machine_summary",
    "machine_edges",
    "package_versions",
    "plot_iterations",
    "plot_outcomes",
    "write_report",
]

# The seed paper's extraction: 90 actions -> converged after 45 iterations with 74 states.
PAPER = {"n_actions": 90, "iterations": 45, "n_states": 74, "converged": True}
OUTCOME_COLOURS = ("#bbbbbb", "#4c72b0", "#dd8452", "#c44e52")  # no contact, slid, tilted, flipped
_PACKAGES = (
    "jax",
    "jaxlib",
    "mujoco",
    "mujoco-mjx",
    "numpy",
    "orbax-checkpoint",
    "matplotlib",
    "polyflap-automata",
    "aalpy",
)


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def package_versions() -> dict[str, str]:
    """Installed versions of the packages a run depends on (plus Python)."""
    out = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _label(y: int) -> str:
    v = mp.LABELS[int(y)]
    return f"{v:+g}" if v else "0"


# --------------------------------------------------------------------------- figures


def plot_iterations(history: list[dict], path: Path, dpi: int = 110) -> None:
    """|Q| and remaining entropy (Σ n·H_Y + Σ n·H_Q) per extraction iteration (cryssmex.md §4)."""
    plt = _plt()
    it = [int(r.get("iteration", i + 1)) for i, r in enumerate(history)]
    q = [int(r.get("n_states", 0)) for r in history]
    hy = [float(r.get("sum_n_HY", 0.0)) for r in history]
    hq = [float(r.get("sum_n_HQ", 0.0)) for r in history]
    fig, ax = plt.subplots(figsize=(7, 3.6), dpi=dpi)
    ax.plot(it, q, "o-", color="#4c72b0", ms=3, label="|Q|")
    ax.set_xlabel("iteration")
    ax.set_ylabel("states |Q|", color="#4c72b0")
    ax2 = ax.twinx()
    ax2.plot(it, hy, "s--", color="#dd8452", ms=3, label="Σ n·H_Y")
    ax2.plot(it, hq, "^:", color="#55a868", ms=3, label="Σ n·H_Q")
    ax2.set_ylabel("remaining entropy")
    lines = ax.get_lines() + ax2.get_lines()
    ax.legend(lines, [str(ln.get_label()) for ln in lines], loc="upper left", fontsize=8)
    ax.set_title("CrySSMEx extraction")
    fig.tight_layout()
    _io.write_with(path, lambda p: fig.savefig(p, format="png"))
    plt.close(fig)


def plot_outcomes(dataset: Any, path: Path, dpi: int = 110) -> None:
    """Outcome class of every simulated push on the grid: start position x angle, a panel per speed."""
    plt = _plt()
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    acts = dataset.actions
    pos, spd, ang = (
        np.asarray(acts.start_position),
        np.asarray(acts.speed),
        np.asarray(acts.angle),
    )
    grid = np.full((3, 18, 61), np.nan)  # [speed, position, angle - 60]
    grid[spd, pos, ang - 60] = np.asarray(dataset.outcome, dtype=np.float64)
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.2), dpi=dpi, sharey=True)
    cmap = ListedColormap(OUTCOME_COLOURS).with_extremes(bad="white")
    for s, ax in enumerate(axes):
        ax.imshow(
            np.ma.masked_invalid(grid[s]),
            cmap=cmap,
            vmin=-0.5,
            vmax=3.5,
            aspect="auto",
            origin="lower",
            extent=(59.5, 120.5, -0.5, 17.5),
            interpolation="nearest",
        )
        ax.set_title(f"speed {s} ({('low', 'medium', 'high')[s]})")
        ax.set_xlabel("push angle Θ (deg)")
        ax.axhline(8.5, color="k", lw=0.5)
    axes[0].set_yticks(range(18))
    axes[0].set_yticklabels(
        [f"{p} {('F', 'B')[p // 9]}{'LCT'[(p % 9) // 3]}{'lmr'[p % 3]}" for p in range(18)],
        fontsize=6,
    )
    axes[0].set_ylabel("start position (F/B front/back, L/C/T height, l/m/r side)")
    handles = [Patch(color=c, label=n) for c, n in zip(OUTCOME_COLOURS, mp.OUTCOMES, strict=True)]
    handles.append(Patch(facecolor="white", edgecolor="k", label="not simulated"))
    fig.legend(handles=handles, loc="lower center", ncol=5, fontsize=8)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    _io.write_with(path, lambda p: fig.savefig(p, format="png"))
    plt.close(fig)


def machine_edges(machine: Any) -> dict[tuple[int, int], dict[int, list[int]]]:
    """{(q, q'): {y: sorted inputs x}} over the machine's observed transitions."""
    t = machine.transitions
    edges: dict[tuple[int, int], dict[int, set[int]]] = collections.defaultdict(
        lambda: collections.defaultdict(set)
    )
    for q, x, y, q2, n in zip(t.q, t.x, t.y, t.next_q, t.count, strict=True):
        if n > 0:
            edges[(int(q), int(q2))][int(y)].add(int(x))
    return {k: {y: sorted(xs) for y, xs in v.items()} for k, v in edges.items()}


def edge_counts(machine: Any) -> dict[tuple[int, int], int]:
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
    machine: Any,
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
    plt = _plt()
    from matplotlib.patches import Circle, FancyArrowPatch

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


def draw_machine_summary(
    machine: Any, config: ExperimentConfig, path: Path, *, initial: int = 0, dpi: int = 110
) -> None:
    """Legible picture of a big machine: its states' model vectors as polyflap poses.

    Left: each state's model vectors (unscaled back to metres / radians) in the first two chosen
    pose components; right: the next two (e.g. tilt angles), marker size ~ events leaving the
    state. The graph of the most visited states is drawn separately (machine_top.png).
    """
    plt = _plt()
    comps = list(config.events.state)
    scale = np.asarray(config.events.scales)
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
            v = v / scale[None, :]
            size = 8 + 60 * math.sqrt(visits[q] / max(visits.max(), 1.0))
            ax.scatter(v[:, i], v[:, j], s=size, color=cmap(q % 20), alpha=0.7, lw=0)
        ax.set_xlabel(f"{comps[i]} ({'m' if comps[i] in 'xyz' else 'rad'})")
        ax.set_ylabel(f"{comps[j]} ({'m' if comps[j] in 'xyz' else 'rad'})")
        ax.grid(alpha=0.3)
    fig.suptitle(
        f"{int(machine.n_states)} states: model vectors as polyflap poses "
        "(colour = state, size ~ events leaving it)",
        fontsize=10,
    )
    fig.tight_layout()
    _io.write_with(path, lambda p: fig.savefig(p, format="png"))
    plt.close(fig)


def _render_svg(dot_path: Path) -> Path | None:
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


# --------------------------------------------------------------------------- report


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if math.isnan(v):
            return "–"
        return f"{v:.{digits}f}"
    return str(v)


def _encoding_text(config: ExperimentConfig, ev: dict, rows: list[dict]) -> str:
    enc = config.encoding
    parts = [
        n
        for n, on in (
            ("start position", enc.position),
            ("speed", enc.speed),
            ("time step", enc.time_step),
        )
        if on
    ]
    if enc.angle != "none":
        parts.insert(2, "angle" if enc.angle == "exact" else f"angle in {enc.angle_bin_deg}° bins")
    n_obs, one = ev["n_inputs_observed"], ev["n_symbols_in_one_push_only"]
    lines = [
        f"Input symbol = enumeration of ({', '.join(parts) or 'nothing'}); alphabet size "
        f"{ev['n_input_symbols']}, {n_obs} symbols observed in the training pushes, "
        f"{one} of them ({100.0 * one / max(n_obs, 1):.0f} %) in one push only, "
        f"{ev['mean_pushes_per_symbol']:.2f} pushes per symbol on average.",
        "",
    ]
    held = [r for r in rows if r.get("method") == "CrySSMEx"]
    unseen = held[0].get("unseen_input_fraction") if held else None
    if n_obs and one == n_obs:
        lines.append(
            "Every input symbol occurs in one push only: the machine is a lookup table (one state "
            "suffices to be deterministic, the pose carries nothing), and it knows nothing about "
            "an unseen push"
            + (
                f" ({100 * unseen:.0f} % of held-out steps have a symbol never seen)."
                if unseen is not None
                else "."
            )
        )
    else:
        lines.append(
            "Symbols recur across pushes, so one symbol can be followed by different outputs in "
            "different pushes; the machine is deterministic only when the polyflap pose "
            "(quantized into states) tells those situations apart: the states have to carry the "
            "difference."
        )
    return "\n".join(lines)


def write_report(
    config: ExperimentConfig,
    out: Path,
    dataset: Any,
    machine: Any,
    events: dict,
    extraction: dict,
    rows: list[dict],
    timings: dict[str, float],
    resumed: tuple[str, ...],
) -> tuple[list[str], bool]:
    """Write summary.json, report.md, the figures and machine.dot; returns (files, skipped)."""
    if (out / "summary.json").is_file() and (out / "report.md").is_file():
        return list(_io.read_json(out / "summary.json")["files"]), True
    rep = config.report
    files: list[str] = [
        "config.json",
        "dataset.npz",
        "events.json",
        "checkpoints/",
        "machine.json",
        "extraction.json",
        "evaluation.json",
        "timings.json",
    ]
    notes: list[str] = []

    plot_iterations(extraction["history"], out / "iterations.png", rep.dpi)
    plot_outcomes(dataset, out / "outcomes.png", rep.dpi)
    files += ["iterations.png", "outcomes.png"]

    frame_ok = False
    if rep.render_frame and len(dataset.actions):
        i = min(rep.frame_push, len(dataset.actions) - 1)
        f = (
            int(dataset.length[i])
            if rep.frame_index < 0
            else min(rep.frame_index, int(dataset.length[i]))
        )
        try:
            _io.write_with(
                out / "frame.png", lambda p: mp.render_frame(config.sim_config(), dataset, i, f, p)
            )
            frame_ok = True
            files.append("frame.png")
        except (
            Exception
        ) as e:  # rendering needs an OpenGL context; the report says why it is absent
            notes.append(f"scene frame not rendered: {type(e).__name__}: {e}")
    gif_ok = False
    if frame_ok and rep.animation:
        fps = 1.0 / config.push.sample_period  # one frame per record, played in real time
        _io.write_with(
            out / "push.gif",
            lambda p: mp.render_animation(config.sim_config(), dataset, i, p, fps=fps),
        )
        gif_ok = True
        files.append("push.gif")

    # Initial state = the quantized resting pose (first frame of the first push).
    cols = np.asarray(config.events.indices)
    start = np.asarray(dataset.poses[0, 0], np.float64)[cols] * np.asarray(config.events.scales)
    initial = int(np.asarray(machine.quantize(start[None, :]))[0])
    kind = "moore" if config.name.startswith("five") else "mealy"
    _io.write_text(out / "machine.dot", machine.to_dot(kind=kind))
    files.append("machine.dot")
    if _render_svg(out / "machine.dot") is not None:
        files.append("machine.svg")
    n_states = int(machine.n_states)
    n_edges = len(edge_counts(machine))
    if n_states <= rep.max_drawn_states and n_edges <= 4 * rep.max_drawn_states:
        draw_machine(machine, out / "machine.png", initial=initial, dpi=rep.dpi)
        files.append("machine.png")
    else:
        draw_machine_summary(machine, config, out / "machine.png", initial=initial, dpi=rep.dpi)
        t = machine.transitions
        visits = np.bincount(
            np.asarray(t.q, np.int64), weights=np.asarray(t.count, np.float64), minlength=n_states
        )
        top = sorted(np.argsort(-visits, kind="stable")[: min(8, rep.max_drawn_states)].tolist())
        if initial not in top:
            top = sorted([initial, *top[:-1]])
        draw_machine(
            machine,
            out / "machine_top.png",
            initial=initial,
            states=top,
            dpi=rep.dpi,
            counts_only=True,
            title=f"the {len(top)} most visited of {n_states} states (arrows: number of events)",
        )
        files += ["machine.png", "machine_top.png"]

    outcome_counts = collections.Counter(int(o) for o in np.asarray(dataset.outcome))
    versions = package_versions()
    summary = {
        "name": config.name,
        "description": config.description,
        "n_actions": len(dataset.actions),
        "n_train_pushes": events["n_train_pushes"],
        "n_held_out_pushes": events["n_held_out_pushes"],
        "n_events": events["n_events"],
        "n_inputs": events["n_inputs_observed"],
        "n_input_symbols": events["n_input_symbols"],
        "n_symbols_in_one_push_only": events["n_symbols_in_one_push_only"],
        "n_outputs": extraction["n_outputs"],
        "iterations": extraction["iterations"],
        "n_states": extraction["n_states"],
        "converged": extraction["converged"],
        "stop_reason": extraction["stop_reason"],
        "outcomes": {mp.OUTCOMES[k]: outcome_counts.get(k, 0) for k in range(len(mp.OUTCOMES))},
        "evaluation": rows,
        "timings": dict(timings),
        "resumed_stages": list(resumed),
        "package_versions": versions,
        "dataset_hash": events["dataset_hash"],
        "paper": PAPER,
        "config": config_to_dict(config),
        "notes": notes,
    }
    files += ["summary.json", "report.md"]
    summary["files"] = files

    lines = [f"# {config.name}", "", config.description, ""]
    lines += [
        "## Result beside the paper",
        "",
        "| | paper (seed paper, Sec. 4) | this run |",
        "|---|---|---|",
        f"| actions | {PAPER['n_actions']} | {len(dataset.actions)} |",
        f"| events (training) | – | {events['n_events']} |",
        f"| input symbols observed | – | {events['n_inputs_observed']} |",
        f"| iterations | {PAPER['iterations']} | {extraction['iterations']} |",
        f"| states | {PAPER['n_states']} | {extraction['n_states']} |",
        f"| converged (deterministic) | yes | {_fmt(extraction['converged'])} "
        f"({extraction['stop_reason']}) |",
        "",
    ]
    lines += ["## Extraction", "", "![|Q| and remaining entropy per iteration](iterations.png)", ""]
    lines += ["## Pushes", "", "| outcome | pushes |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in summary["outcomes"].items()]
    lines += ["", "![outcome of every push on the action grid](outcomes.png)", ""]
    if frame_ok:
        lines += ["## Scene", "", "![rendered scene frame](frame.png)", ""]
    if gif_ok:
        a = dataset.actions[i]
        lines += [
            f"Push {i} (start position {a[0]}, speed {a[1]}, angle {a[2]}°), animated:",
            "",
            "![animation of one push](push.gif)",
            "",
        ]
    lines += [
        "## Automaton",
        "",
        f"{n_states} states; the resting pose quantizes to q{initial}. "
        "Graphviz source: `machine.dot`; reload with `cx.Machine.from_json`.",
        "",
        "![automaton](machine.png)",
        "",
    ]
    if (out / "machine_top.png").is_file() and "machine_top.png" in files:
        lines += ["![most visited states](machine_top.png)", ""]
    lines += [
        "## Held-out evaluation",
        "",
        f"{events['n_held_out_pushes']} held-out pushes (seeded split, fraction "
        f"{config.evaluation.held_out_fraction}), starting from the quantized first pose and "
        "feeding the input symbols. Accuracy: the most probable next output is the true one. "
        "Log-likelihood: mean ln max(p(true output), eps) per step with "
        f"eps = {config.evaluation.eps:g}; a step without mass (no observed transition, or "
        "an input symbol never seen) counts as wrong and scores ln eps.",
        "",
        "| method | accuracy | acc. (steps with mass) | log-lik./step | no-mass steps "
        "| unseen-symbol steps | states | steps |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['method']} | {r['error']} | | | | | | |")
            continue
        lines.append(
            f"| {r['method']} | {_fmt(r.get('accuracy'))} | {_fmt(r.get('accuracy_with_mass'))} "
            f"| {_fmt(r.get('log_likelihood_per_step'))} "
            f"| {_fmt(r.get('no_mass_fraction'))} | {_fmt(r.get('unseen_input_fraction'))} "
            f"| {_fmt(r.get('n_states'))} | {_fmt(r.get('n_steps'))} |"
        )
    lines += ["", "## Input encoding", "", _encoding_text(config, events, rows), ""]
    if rep.note:
        lines += [rep.note.strip(), ""]
    lines += ["## Timings", "", "| stage | seconds |", "|---|---|"]
    order = ("simulate", "events", "extract", "evaluate", "report")
    for k in sorted(timings, key=lambda k: order.index(k) if k in order else len(order)):
        lines.append(f"| {k} | {timings[k]:.1f} |")
    if resumed:
        lines += ["", f"Resumed: {', '.join(resumed)} reused from an earlier run."]
    lines += ["", "## Versions", "", ", ".join(f"{k} {v}" for k, v in versions.items()), ""]
    if notes:
        lines += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    lines += ["## Files", "", ", ".join(f"`{f}`" for f in files), ""]
    _io.write_text(out / "report.md", "\n".join(lines))
    _io.write_json(out / "summary.json", summary)
    return files, False
