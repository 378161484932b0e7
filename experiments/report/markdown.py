"""The report stage: summary.json, report.md, report.html, states.json, the figures, the scene,
machine.dot.

``write_report`` describes the states (``experiments.report.states``), draws
(``figures``, ``automaton``, ``gallery``, ``forecasts``, ``mjx_polyflap.render_frame`` /
``render_animation``), writes the Markdown report beside the paper's numbers and converts it into
the self-contained ``report.html`` (``html``). Every figure is a ``Figure`` record (file, pixel
size, one-line caption), listed in ``summary.json`` under ``figures``.
"""

from __future__ import annotations

import collections
import dataclasses
import importlib.metadata
import math
import platform
from collections.abc import Sequence
from typing import Any

import numpy as np

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.config import ExperimentConfig, run_description
from experiments.evaluate import (
    LOOKUPS,
    METHOD_MACHINE,
    MODE_OPEN_LOOP,
    PAIRED_TEST,
    PROB_FLOOR,
    SPLIT_TABLES,
    EvalRecord,
    Stat,
    find_record,
    label,
    paired_p,
)
from experiments.events import push_states
from experiments.records import EventsRecord, ExtractionRecord
from experiments.report.automaton import (
    EDGE_SHARE,
    LABEL_COUNT,
    LABELLED_BIG,
    MAIN_EDGES,
    MAIN_SHARE,
    automaton_dot,
    draw_automaton,
    drawn_in_full,
    drawn_states,
    dynamics_positions,
    graphviz_grid,
    graphviz_positions,
    machine_edges,
    symbols_key,
    symbols_text,
)
from experiments.report.compare import compare_markdown, has_peers, size_note, size_text
from experiments.report.figures import Figure, caption, plot_iterations, plot_outcomes
from experiments.report.forecasts import PushForecast, held_out_forecasts, plot_forecasts
from experiments.report.gallery import render_gallery
from experiments.report.html import report_html
from experiments.report.states import (
    StateInfo,
    describe_states,
    short_text,
    states_json,
    visit_order,
)
from experiments.rundir import RunDir
from experiments.summary import ReportSummary

__all__ = ["PAPER", "REPORT_FILES", "ReportInputs", "package_versions", "write_report"]

# The seed paper's extraction: 90 actions -> converged after 45 iterations with 74 states.
PAPER = {"n_actions": 90, "iterations": 45, "n_states": 74, "converged": True}
_PACKAGES = (
    "jax",
    "jaxlib",
    "mujoco",
    "mujoco-mjx",
    "numpy",
    "scipy",
    "orbax-checkpoint",
    "matplotlib",
    "polyflap-automata",
    "aalpy",
)
# What a report-only config change removes so that the report is redone.
REPORT_FILES = ("summary.json", "report.md", "report.html")
# Everything else the report stage may draw or write: removed before a report is redone, so a
# figure the new settings leave out (report.render_frame = false) does not outlive its report.
DRAWN_FILES = (
    "iterations.png",
    "outcomes.png",
    "frame.png",
    "push.gif",
    "states.json",
    "machine.dot",
    "machine.png",
    "machine.svg",
    "gallery.png",
    "gallery",
    "forecast_*.png",
)
STAGE_ORDER = ("simulate", "events", "extract", "evaluate", "report")


@dataclasses.dataclass(frozen=True)
class ReportInputs:
    """What the report stage reads from the earlier stages."""

    dataset: mp.Dataset
    machine: cx.Machine
    events: EventsRecord
    extraction: ExtractionRecord
    rows: tuple[EvalRecord, ...]  # evaluation.json's k-fold records
    resumed: tuple[str, ...]


def package_versions() -> dict[str, str]:
    """Installed versions of the packages a run depends on (plus Python)."""
    out = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if math.isnan(v):
            return "–"
        return f"{v:z.{digits}f}"  # z: -0.001 reads 0.00, not -0.00
    return str(v)


def _encoding_text(config: ExperimentConfig, ev: EventsRecord, rows: Sequence[EvalRecord]) -> str:
    enc = config.encoding
    parts = [
        n
        for n, on in (
            ("start position", enc.position),
            ("speed", enc.speed),
            (f"contact phase in {enc.contact_bin_mm} mm bins", enc.contact_phase),
            ("time step", enc.time_step),
        )
        if on
    ]
    if enc.angle != "none":
        parts.insert(2, "angle" if enc.angle == "exact" else f"angle in {enc.angle_bin_deg}° bins")
    n_obs, one = ev.n_inputs_observed, ev.n_symbols_in_one_push_only
    lines = [
        f"Input symbol = enumeration of ({', '.join(parts) or 'nothing'}); alphabet size "
        f"{ev.n_input_symbols}, {n_obs} symbols observed in the training pushes, "
        f"{one} of them ({100.0 * one / max(n_obs, 1):.0f} %) in one push only, "
        f"{ev.mean_pushes_per_symbol:.2f} pushes per symbol on average.",
        "",
    ]
    held = find_record(rows, METHOD_MACHINE, MODE_OPEN_LOOP)
    unseen = held.details.get("unseen_input_fraction") if held is not None else None
    if unseen is not None and math.isnan(unseen):
        unseen = None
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
    elif n_obs and one > n_obs / 2:
        lines.append(
            f"Most input symbols ({100.0 * one / n_obs:.0f} %) occur in one push only: at them the "
            "machine is close to a lookup table and knows little about an unseen push. The "
            "others recur across pushes, and where one is followed by different outputs the "
            "states have to carry the difference."
        )
    else:
        lines.append(
            "Symbols recur across pushes, so one symbol can be followed by different outputs in "
            "different pushes; the machine is deterministic only when the polyflap pose "
            "(quantized into states) tells those situations apart: the states have to carry the "
            "difference."
        )
    return "\n".join(lines)


def write_report(config: ExperimentConfig, rd: RunDir, inp: ReportInputs) -> tuple[list[str], bool]:
    """Write summary.json, report.md, report.html, states.json, the figures and machine.dot;
    returns (files, reused)."""
    if rd.exists(*REPORT_FILES):
        return list(rd.read_json("summary.json")["files"]), True
    rd.remove(*(p.name for pattern in DRAWN_FILES for p in rd.path.glob(pattern)))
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
        "provenance.json",
        *(["folds/"] if (rd.path / "folds").is_dir() else []),
    ]
    notes: list[str] = []
    figs: dict[str, Figure] = {}

    def add(fig: Figure, text: str) -> None:
        figs[fig.file] = caption(fig, text)
        files.append(fig.file)

    add(
        plot_iterations(inp.extraction.history, rd / "iterations.png", rep.dpi),
        "States and remaining entropy per extraction iteration: each iteration splits (state, "
        "input) pairs whose outputs or next states part, then merges equivalent states; the "
        "entropy can rise when a split adds states, and the run stops for the reason in the "
        "table above.",
    )
    add(
        plot_outcomes(inp.dataset, rd / "outcomes.png", rep.dpi),
        "Outcome class of every simulated push by start position and push angle, one panel per "
        "speed: where on the action grid the polyflap slides, tilts or flips.",
    )
    scene = _render_scene(config, rd, inp.dataset, files, notes, figs)
    infos = describe_states(inp.machine, inp.dataset, config, inp.events.train)
    rd.write_json("states.json", states_json(infos))
    files.append("states.json")
    starts, n_states, hover = _draw_automaton(
        config, rd, inp.machine, inp.dataset, infos, files, notes, add
    )
    _draw_gallery(config, rd, infos, files, notes, add, hover)
    forecasts = _draw_forecasts(config, rd, inp, notes, add)
    files += ["summary.json", "report.md", "report.html"]
    summary = _summary(config, rd, inp, notes, files, figs, infos, forecasts)
    text = _markdown(config, rd, inp, summary, files, scene, starts, n_states, infos, figs)
    rd.write_text("report.md", text)
    rd.write_text(
        "report.html",
        report_html(
            config.name,
            text,
            rd.path,
            captions={k: f.caption for k, f in figs.items()},
            svg_file="machine.svg",
            svg_replaces="machine.png",
            states=hover,
        ),
    )
    rd.write_json("summary.json", summary.to_dict())
    return files, False


def scene_frame(dataset: mp.Dataset, push: int, frame: int, tilted: float) -> tuple[int, int]:
    """The (push, frame) that ``[report] frame_push`` and ``frame_index`` name (-1: see
    ReportConfig): the push that tilts the polyflap furthest; the frame of a push's largest
    tilt, or its last frame where the tilt stays below ``tilted`` rad."""
    tilt = np.abs(np.asarray(dataset.component("flap.tilt"), np.float64))  # [P, T + 1]
    length = np.asarray(dataset.length)
    live = np.arange(tilt.shape[1])[None, :] <= length[:, None]
    tilt = np.where(live, tilt, 0.0)
    i = int(np.argmax(tilt.max(axis=1))) if push < 0 else min(push, len(length) - 1)
    if frame >= 0:
        return i, min(frame, int(length[i]))
    if tilt[i].max() < tilted:
        return i, int(length[i])
    return i, int(np.argmax(tilt[i]))


def _render_scene(
    config: ExperimentConfig,
    rd: RunDir,
    dataset: mp.Dataset,
    files: list[str],
    notes: list[str],
    figs: dict[str, Figure],
) -> tuple[int | None, bool]:
    """frame.png (and push.gif) of push ``report.frame_push``; returns (that push or None, gif)."""
    rep = config.report
    if not (rep.render_frame and len(dataset.actions)):
        return None, False
    i, f = scene_frame(dataset, rep.frame_push, rep.frame_index, config.labels.tilted)
    try:
        rd.write_with("frame.png", lambda p: mp.render_frame(config.sim_config(), dataset, i, f, p))
    except Exception as e:  # rendering needs an OpenGL context; the report says why it is absent
        notes.append(f"scene frame not rendered: {type(e).__name__}: {e}")
        return None, False
    files.append("frame.png")
    t = f * config.push.sample_period
    figs["frame.png"] = Figure(
        "frame.png",
        640,
        480,
        f"Push {i} at t = {t:.1f} s, rendered offscreen (MuJoCo): the Katana arm's finger ball "
        "and the polyflap as simulated (a picture, no axes).",
    )
    if not rep.animation:
        return i, False
    fps = 1.0 / config.push.sample_period  # one frame per record, played in real time
    rd.write_with(
        "push.gif", lambda p: mp.render_animation(config.sim_config(), dataset, i, p, fps=fps)
    )
    files.append("push.gif")
    figs["push.gif"] = Figure(
        "push.gif",
        480,
        360,
        f"Push {i} animated in real time, one frame per record (the bar at the bottom is the "
        "elapsed share of the push).",
    )
    return i, True


def start_counts(machine: cx.Machine, dataset: mp.Dataset, config: ExperimentConfig) -> np.ndarray:
    """int64 [|Q|]: how many of the dataset's pushes start (their first frame, at rest) in each
    state of ``machine``."""
    firsts = [s[0] for s in push_states(dataset, config.events, range(len(dataset)))]
    q = np.asarray(machine.quantize(np.stack(firsts)), np.int64)  # raw units: the machine
    return np.bincount(q, minlength=int(machine.n_states))  # holds its normaliser


def _start_text(starts: np.ndarray, listed: int = 5) -> str:
    """Where the pushes start, for the automaton's paragraph (:func:`start_counts`)."""
    used = [int(q) for q in np.argsort(-starts, kind="stable") if starts[q] > 0]
    if len(used) == 1:
        return f"every push starts at rest in q{used[0]} (ringed)"
    shown = ", ".join(f"q{q} {starts[q]}" for q in used[:listed])
    more = ", …" if len(used) > listed else ""
    return (
        f"the pushes' first frames, at rest, fall in {len(used)} states (pushes per state: "
        f"{shown}{more}); the ring marks q{used[0]}, the commonest"
    )


def _draw_automaton(
    config: ExperimentConfig,
    rd: RunDir,
    machine: cx.Machine,
    dataset: mp.Dataset,
    infos: Sequence[StateInfo],
    files: list[str],
    notes: list[str],
    add,
) -> tuple[int, int, dict[int, tuple[str, str | None]]]:
    """machine.dot, machine.png, machine.svg; returns (the pushes starting in each state, |Q|,
    the drawn states' hover texts)."""
    rep = config.report
    n_states = int(machine.n_states)
    edges = machine_edges(machine)
    # Every push starts at rest, but its first frame holds its own finger start (and the action's
    # motor features, where the state has them), so the first frames can fall in several cells:
    # the ringed initial state is the one most pushes start in.
    starts = start_counts(machine, dataset, config)
    initial = int(np.argmax(starts))
    states = drawn_states(infos, rep.max_drawn_states, initial)
    fallen = config.labels.flipped_fraction * (math.pi - math.radians(config.scene.fold_angle_deg))
    # what the Graphviz text and the picture both draw by
    drawing = {
        "kind": rep.automaton,
        "initial": initial,
        "fallen": fallen,
        "inputs_text": symbols_text(config.encoding, config.push),
    }
    dot = automaton_dot(infos, edges, states, **drawing)
    rd.write_text("machine.dot", dot)
    files.append("machine.dot")
    pos = graphviz_positions(dot) if rep.layout == "auto" else None
    engine = "graphviz" if pos is not None and set(pos) >= set(states) else "dynamics"
    if engine == "graphviz":
        pos = graphviz_grid(infos, states, pos)
    else:
        pos = dynamics_positions(infos, states, edges)
        if rep.layout == "auto":
            notes.append(
                "Graphviz `dot` is not on PATH: the automaton is laid out by the project "
                "(time of first entry x tilt); install the system package graphviz for dot's layout."
            )
    fig = draw_automaton(
        infos,
        edges,
        states,
        **drawing,
        positions=pos,
        engine=engine,
        n_states=n_states,
        png=rd / "machine.png",
        svg=rd / "machine.svg",
        dpi=rep.dpi,
    )
    left = n_states - len(states)
    add(
        fig,
        "The automaton in columns by when a push typically enters each state (left to right), "
        + (
            "in each column in Graphviz dot's order"
            if engine == "graphviz"
            else "in each column by mean tilt θ, then next to the states it links to"
        )
        + "; an arrow's width is the share of the pushes leaving its state that take it"
        + (f"; {left} rarely visited states left out." if left else "."),
    )
    files.append("machine.svg")
    hover = {q: (short_text(infos[q]), None) for q in states}
    return starts, n_states, hover


def _draw_gallery(
    config: ExperimentConfig,
    rd: RunDir,
    infos: Sequence[StateInfo],
    files: list[str],
    notes: list[str],
    add,
    hover: dict[int, tuple[str, str | None]],
) -> None:
    """gallery.png + gallery/q<k>.png of the most visited states (thumbnails into ``hover``)."""
    rep = config.report
    if rep.gallery_states == 0 or not rep.render_frame:
        return
    top = visit_order(infos)[: rep.gallery_states]
    try:
        fig, thumbs = render_gallery(
            config,
            infos,
            top,
            rd / "gallery",
            rd / "gallery.png",
            n_states=len(infos),
            dpi=rep.dpi,
        )
    except Exception as e:  # rendering needs an OpenGL context; the report says why it is absent
        notes.append(f"state gallery not rendered: {type(e).__name__}: {e}")
        return
    left = len(infos) - len(top)
    add(
        fig,
        "Each state as the polyflap pose it stands for (the mean pose of its frames, rendered), most "
        "visited first, captioned with its description ("
        + ", ".join(sorted({f"'{infos[q].description}'" for q in top}))
        + ")"
        + (f"; {left} less visited states left out." if left else "."),
    )
    files += [thumbs[q] for q in top]
    for q, f in thumbs.items():
        text = short_text(infos[q])
        hover[q] = (hover[q][0] if q in hover else text, f)


def _draw_forecasts(
    config: ExperimentConfig, rd: RunDir, inp: ReportInputs, notes: list[str], add
) -> list[PushForecast]:
    """forecast_best / _median / _worst.png of the held-out pushes (k-fold runs only)."""
    if not config.report.forecasts:
        return []
    if not inp.events.folds:
        notes.append("no forecasts drawn: `[evaluation] folds = 0` holds no push out.")
        return []
    forecasts = held_out_forecasts(config, rd.path, inp.dataset, inp.events)
    for fig in plot_forecasts(
        forecasts, inp.dataset, config.push.sample_period, rd.path, config.report.dpi
    ):
        add(fig, fig.caption)
    return forecasts


def _summary(
    config: ExperimentConfig,
    rd: RunDir,
    inp: ReportInputs,
    notes: list[str],
    files: list[str],
    figs: dict[str, Figure],
    infos: Sequence[StateInfo],
    forecasts: Sequence[PushForecast],
) -> ReportSummary:
    """summary.json of this report."""
    ev, ex, dataset = inp.events, inp.extraction, inp.dataset
    outcome_counts = collections.Counter(int(o) for o in np.asarray(dataset.outcome))
    return ReportSummary(
        name=config.name,
        description=config.description,
        n_actions=len(dataset.actions),
        n_train_pushes=ev.n_train_pushes,
        n_held_out_pushes=ev.n_held_out_pushes,
        n_events=ev.n_events,
        n_inputs=ev.n_inputs_observed,
        n_input_symbols=ev.n_input_symbols,
        n_symbols_in_one_push_only=ev.n_symbols_in_one_push_only,
        n_outputs=ex.n_outputs,
        iterations=ex.iterations,
        n_states=ex.n_states,
        converged=ex.converged,
        stop_reason=ex.stop_reason,
        outcomes={mp.OUTCOMES[k]: outcome_counts.get(k, 0) for k in range(len(mp.OUTCOMES))},
        evaluation=tuple(inp.rows),
        # the stages before this one (the report's own seconds reach timings.json after it)
        timings={k: v for k, v in rd.timings.items() if k != "report"},
        resumed_stages=tuple(inp.resumed),
        package_versions=package_versions(),
        dataset_hash=ev.dataset_hash,
        paper=PAPER,
        config=config,
        notes=tuple(notes),
        files=tuple(files),
        figures=tuple(f.to_dict() for f in figs.values()),
        states=tuple({"q": i.q, "description": i.description, "frames": i.frames} for i in infos),
        forecasts=tuple(fc.summary() for fc in forecasts),
    )


def _states_table(infos: Sequence[StateInfo], limit: int) -> list[str]:
    """The states, most visited first: description, tilt, time of visit, outcomes."""
    order = visit_order(infos)
    lines = [
        "| state | description | its pushes end | frames | pushes | entered with y | "
        "mean θ (rad) | mean time (s) | outcomes of its pushes |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for q in order[:limit]:
        i = infos[q]
        ys = ", ".join(
            f"{k} ({n})" for k, n in sorted(i.entry_outputs.items(), key=lambda kv: -kv[1])
        )
        outs = ", ".join(f"{k} {n}" for k, n in sorted(i.outcomes.items(), key=lambda kv: -kv[1]))
        lines.append(
            f"| q{q} | {i.description} | {i.leads_to} | {i.frames} | {i.pushes} | {ys or '–'} | "
            f"{_fmt(i.mean_tilt_rad, 2)} | {_fmt(i.mean_time_s, 1)} | {outs or '–'} |"
        )
    if len(order) > limit:
        lines.append(
            f"| … | {len(order) - limit} less visited states: `states.json` | | | | | | | |"
        )
    return [*lines, ""]


def _pm(s: Stat) -> str:
    if math.isnan(s.mean):
        return "–"
    return f"{s.mean:.3f}" if math.isnan(s.sd) else f"{s.mean:.3f} ± {s.sd:.3f}"


def _p_value(p: float) -> str:
    """A p-value as the tables print it: 3 decimals, small ones in scientific notation, "–"
    where there is no test."""
    return _fmt(p, 3) if not math.isfinite(p) or p >= 1e-3 else f"{p:.1e}"


def _p(name: str, p: float) -> str:
    return f"{name}: {_p_value(p)}" if name else ""


def evaluation_markdown(
    config: ExperimentConfig, ev: EventsRecord, records: Sequence[EvalRecord]
) -> list[str]:
    """The report's detailed evaluation table (evaluation.json's records, one row each) of the
    first split table present ("pushes" when run); every table: :func:`split_tables_markdown`."""
    k = config.evaluation.folds
    lines = ["## Evaluation", ""]
    present = [t for t in SPLIT_TABLES if any(r.split == t for r in records)]
    if present and present[0] != "pushes":
        lines += [f"Split shown here: `{present[0]}` (every split: *Results per split*).", ""]
    records = [r for r in records if not present or r.split == present[0]]
    if k:
        lines += [
            f"{k}-fold cross-validation over the {ev.n_train_pushes} pushes (seeded partition, "
            f"seed {config.evaluation.seed}): each fold extracts its own machine from the other "
            "folds' pushes and is scored on its own; mean ± sd over the folds. The machine drawn "
            "above is the one extracted from all pushes. Modes (experiments.evaluate): *one "
            "step* predicts y_{t+1} from the observed state s_t (the baselines persistence and "
            "Markov from the observed y_t) and x_{t+1}; *next state* the quantized s_{t+1}; "
            "*filtered* carries a belief updated with every observed pose"
            + (" and output" if config.evaluation.filter_outputs else "")
            + "; *forecast h* predicts y_{t+h} open loop from the observed state at every t "
            "(*to end*: every later step of the push); *open loop* from the first pose only; "
            "*training* is open loop on the fold's own training pushes (how well the machine "
            "fits what it was extracted from); "
            "*outcome* the push's outcome class before the push, the machine's read off its "
            + (
                "final state crossed with the labels the open loop has shown"
                if config.evaluation.outcome == "label_set"
                else "final state"
            )
            + ". Accuracy: the most probable "
            "target is the true one. Log-likelihood: mean ln max(p(true), eps) per step, "
            f"eps = {PROB_FLOOR:g}. A step where a method has no mass (an unseen symbol, or an "
            "unseen (state, symbol) pair the back-off below leaves empty) gets the per-symbol "
            "distribution of training, else the majority, for every "
            "method alike; *no-mass* is the fraction of such steps before that fallback, *common* "
            "scores only the steps where every method of the mode has mass. *Smoothed*: the "
            "log-likelihood of (1 − λ) p + λ p_fallback at the steps with mass (the same fallback "
            "mixed in, so a transition the counts never saw is not scored as probability 0), λ "
            "chosen per method and mode on an inner split of each fold's training pushes (fold "
            "mean in brackets); accuracy is always the unsmoothed distribution's. p: "
            f"{PAIRED_TEST} against the best baseline of the mode in that metric.",
            "",
        ]
    else:
        lines += ["`[evaluation] folds = 0`: no held-out evaluation, only the training fit.", ""]
    lines += [
        "| mode | method | accuracy | acc. (common steps) | log-lik./step "
        "| smoothed log-lik. (λ) | no-mass | p accuracy | p log-lik. | p smoothed | size |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        plain = r.baseline or r.method in LOOKUPS
        name = label(r.method) if plain else f"**{label(r.method)}**"
        lam = r.smoothing_weight.mean
        smooth = _pm(r.log_likelihood_smoothed) + (f" ({lam:.2g})" if math.isfinite(lam) else "")
        lines.append(
            f"| {r.label} | {name} | {_pm(r.accuracy)} | {_pm(r.accuracy_common)} "
            f"| {_pm(r.log_likelihood)} | {smooth} | {_fmt(r.no_mass_fraction.mean)} "
            f"| {_p(r.versus_accuracy, r.p_accuracy)} "
            f"| {_p(r.versus_log_likelihood, r.p_log_likelihood)} "
            f"| {_p(r.versus_log_likelihood_smoothed, r.p_log_likelihood_smoothed)} "
            f"| {size_text(r)} |"
        )
    lines += ["", size_note(records)]
    gap = [r for r in records if "unseen_pair" in r.details]
    for r in gap:
        d = r.details
        lines += [
            "",
            f"One step: {100 * d['unseen_pair']:.1f} % of the queries (Λ(s_t), x_{{t+1}}) reach a "
            f"(state, symbol) pair the machine never saw ({100 * d['unseen_symbol']:.1f} % an "
            f"unseen symbol, {100 * d['unseen_state']:.1f} % a state without transitions); "
            f'`[evaluation] backoff = "{config.evaluation.backoff}"` predicts them'
            + {
                "none": " not at all (the shared fallback does).",
                "state": " from the state's own transitions over all inputs "
                "(experiments.evaluate.state_backoff).",
                "product": " from the state's own transitions over all inputs weighted by the "
                "symbol's p(y | x) / p(y) (experiments.evaluate.state_backoff).",
            }[config.evaluation.backoff],
        ]
    kept = [r for r in records if "prior_kept_fraction" in r.details]
    for r in kept:
        lines += [
            "",
            f"Filtered: on {100 * r.details['prior_kept_fraction']:.1f} % of the steps the "
            "machine's own prediction gave the observed state no mass and the belief kept its "
            "prior (elsewhere the hard quantizer collapses it onto the observed state, as in one "
            "step).",
        ]
    return lines


_TABLE_TITLES = {
    "pushes": "random pushes held out",
    "start_positions": "whole start positions held out",
    "angle_bands": "interior angle bands held out (interpolation)",
    "angle_extrapolation": "the lowest and highest angle band held out (extrapolation)",
    "speeds": "the middle speed held out, the outer two trained",
}


def _grid_modes(records: Sequence[EvalRecord]) -> list[tuple[str, int | None]]:
    order = []
    for r in records:
        key = (r.mode, r.horizon)
        if r.mode not in ("training", "next_state", "filtered") and key not in order:
            order.append(key)
    return order


def learning_seconds(rd: RunDir, ev: EventsRecord) -> dict[str, Stat]:
    """Per results table: the seconds of each fold machine's extraction (the sum of its
    iterations' ``seconds`` in ``<fold>/extraction.json``), as a Stat over the folds."""
    units = [("pushes", f"folds/{k}") for k in range(len(ev.folds))]
    units += [(d["table"], f"folds/{d['kind']}/{d['index']}") for d in ev.splits]
    out: dict[str, list[float]] = {}
    for table, name in units:
        if rd.exists(f"{name}/extraction.json"):
            hist = rd.read_json(f"{name}/extraction.json").get("history", [])
            out.setdefault(table, []).append(float(sum(h.get("seconds", 0.0) for h in hist)))
    return {t: Stat.of(v) for t, v in out.items()}


ALPHA = 0.05  # the significance level of the worded verdicts


def _who(method: str) -> str:
    if method == METHOD_MACHINE:
        return f"**{method}**"
    return f"the lookup `{method}`" if method in LOOKUPS else label(method)


def split_verdict(rows: Sequence[EvalRecord]) -> str:
    """One sentence on who wins in each mode of one split's records: the best mean accuracy,
    and whether it differs from the machine's (or the machine from the runner-up) at p < ALPHA
    in :data:`PAIRED_TEST` over the folds."""
    parts, wins = [], 0
    for m, h in _grid_modes(rows):
        cand = [r for r in rows if (r.mode, r.horizon) == (m, h) and math.isfinite(r.accuracy.mean)]
        if not cand:
            continue
        name = next(iter(cand)).label
        cand.sort(key=lambda r: (-r.accuracy.mean, r.method != METHOD_MACHINE))
        best = cand[0]
        ours = next((r for r in cand if r.method == METHOD_MACHINE), None)
        if ours is None:
            parts.append(f"{name}: {_who(best.method)} ({best.accuracy.mean:.3f}; no CrySSMEx)")
            continue
        other = cand[1] if best is ours and len(cand) > 1 else best
        if other is ours:
            parts.append(f"{name}: **{METHOD_MACHINE}** alone ({ours.accuracy.mean:.3f})")
            continue
        p = paired_p(other.accuracy.folds, ours.accuracy.folds)
        if not math.isfinite(p):
            sig = "no test"
        else:
            sig = ("significant" if p < ALPHA else "not significant") + f", p {_p_value(p)}"
        if best is ours and ours.accuracy.mean > other.accuracy.mean:
            wins += 1
            parts.append(
                f"{name}: **{METHOD_MACHINE}** {ours.accuracy.mean:.3f} ahead of "
                f"{_who(other.method)} {other.accuracy.mean:.3f} ({sig})"
            )
        elif best.accuracy.mean == ours.accuracy.mean:
            parts.append(
                f"{name}: **{METHOD_MACHINE}** tied with {_who(other.method)} "
                f"({ours.accuracy.mean:.3f})"
            )
        else:
            parts.append(
                f"{name}: {_who(best.method)} {best.accuracy.mean:.3f} ahead of "
                f"**{METHOD_MACHINE}** {ours.accuracy.mean:.3f} ({sig})"
            )
    if not parts:
        return ""
    return (
        f"Who wins (best mean accuracy; significance at p < {ALPHA}): {'; '.join(parts)}. "
        f"CrySSMEx has the best mean in {wins} of {len(parts)} modes."
    )


def split_tables_markdown(
    records: Sequence[EvalRecord],
    ev: EventsRecord,
    learning: dict[str, Stat] | None = None,
    *,
    verdicts: bool = False,
) -> list[str]:
    """One results table per split (``EvalRecord.split``): method x mode accuracy, mean ± sd
    over the folds, with the paired test of each method against the machine; the machine's
    states and learning time under each table (with ``verdicts``, :func:`split_verdict` too).
    The report's Markdown and HTML both show it."""
    learning = learning or {}
    lines = ["## Results per split", ""]
    lines += [
        "Accuracy per method (rows) and mode (columns), mean ± sd over the folds of each split; "
        f"p: {PAIRED_TEST} of the method against CrySSMEx over the folds (how far the folds' "
        "training sets overlap: under each table's title). Lookups: "
        + "; ".join(f"`{k}` = {label(k)}" for k in LOOKUPS)
        + ".",
        "",
    ]
    groups = {}
    for d in ev.splits:
        groups.setdefault(d["table"], []).append(d["group"])
    for table in SPLIT_TABLES:
        rows = [r for r in records if r.split == table]
        if not rows:
            continue
        modes = _grid_modes(rows)
        n_folds = max(len(r.accuracy.folds) for r in rows)
        lines += [f"### {table}: {_TABLE_TITLES[table]}", ""]
        if table in groups:
            lines += ["Folds: " + "; ".join(groups[table]) + ".", ""]
        if n_folds < 2:
            lines += [f"{n_folds} fold: no paired test over folds is possible.", ""]
        else:
            overlap = _overlap_text(ev, table, n_folds)
            lines += [overlap, ""] if overlap else []
        head = [
            "forecast to end"
            if m == "forecast" and h is None
            else f"forecast h={h}"
            if m == "forecast"
            else m.replace("_", " ")
            for m, h in modes
        ]
        lines += ["| method | " + " | ".join(head) + " |", "|---" * (len(head) + 1) + "|"]
        methods = list(dict.fromkeys(r.method for r in rows))
        for method in methods:
            cells = []
            for m, h in modes:
                r = find_record(rows, method, m, h, table)
                ours = find_record(rows, METHOD_MACHINE, m, h, table)
                if r is None:
                    cells.append("–")
                    continue
                cell = _pm(r.accuracy)
                if ours is not None and method != METHOD_MACHINE and n_folds >= 2:
                    pv = paired_p(r.accuracy.folds, ours.accuracy.folds)
                    if math.isfinite(pv):
                        cell += f" (p {_p_value(pv)})"
                cells.append(cell)
            name = f"**{method}**" if method == METHOD_MACHINE else label(method)
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        ours = next((r for r in rows if r.method == METHOD_MACHINE), None)
        facts = []
        if ours is not None:
            facts.append(f"CrySSMEx states per fold: {_pm(ours.n_states)}")
        if table in learning:
            facts.append(f"learning time per fold machine: {_pm(learning[table])} s")
        if facts:
            lines += ["", "; ".join(facts) + "."]
        if verdicts and split_verdict(rows):
            lines += ["", split_verdict(rows)]
        lines.append("")
    return lines


def _fold_tests(ev: EventsRecord, table: str) -> list[set[int]]:
    """The held-out pushes of each fold of results table `table` (``ev.folds`` for "pushes",
    the ``test`` of ``ev.splits`` for the others; [] where they are not recorded)."""
    if table == "pushes":
        return [set(f) for f in ev.folds]
    tests = [d.get("test") for d in ev.splits if d["table"] == table]
    return [set(t) for t in tests] if tests and all(t is not None for t in tests) else []


def _overlap_text(ev: EventsRecord, table: str, k: int) -> str:
    """How much the training sets of the `k` folds of `table` share, and what that means for the
    paired test: disjoint (k = 2 folds partitioning the pushes), else the mean share of a
    fold's training pushes that another fold trains on too ((k - 2)/(k - 1) for k equal folds
    partitioning the pushes, the "pushes" table). "" where the folds are not recorded."""
    tests = _fold_tests(ev, table)
    if len(tests) != k:
        if table != "pushes":
            return ""
        share = (k - 2) / (k - 1)  # a seeded k-fold partition of the pushes
    else:
        every = set(ev.train).union(*tests)
        trains = [every - t for t in tests]
        share = float(
            np.mean(
                [
                    len(a & b) / max(len(a), 1)
                    for i, a in enumerate(trains)
                    for j, b in enumerate(trains)
                    if i != j
                ]
            )
        )
    if share == 0:
        return (
            f"The {k} folds' training sets share no pushes, and neither do their test sets "
            "(each fold trains on the other's test pushes)."
            if k == 2
            else f"The {k} folds' training sets share no pushes."
        )
    return (
        f"Two training sets of the {k} folds share {100 * share:.0f} % of their pushes (mean over "
        "the pairs), so the fold values are not independent and p is optimistic."
    )


def _markdown(
    config: ExperimentConfig,
    rd: RunDir,
    inp: ReportInputs,
    summary: ReportSummary,
    files: list[str],
    scene: tuple[int | None, bool],
    starts: np.ndarray,
    n_states: int,
    infos: Sequence[StateInfo],
    figs: dict[str, Figure],
) -> str:
    ev, ex, dataset = inp.events, inp.extraction, inp.dataset

    def image(name: str, alt: str) -> list[str]:
        """The image and its one-line caption (in italics), or nothing if it was not drawn."""
        if name not in figs:
            return []
        return [f"![{alt}]({name})", "", f"*{figs[name].caption}*", ""]

    timings, notes = summary.timings, summary.notes
    lines = [f"# {config.name}", "", run_description(config), ""]
    lines += [
        "## Result beside the paper",
        "",
        "| | paper (seed paper, Sec. 4) | this run |",
        "|---|---|---|",
        f"| actions | {PAPER['n_actions']} | {len(dataset.actions)} |",
        f"| events (training) | – | {ev.n_events} |",
        f"| input symbols observed | – | {ev.n_inputs_observed} |",
        f"| iterations | {PAPER['iterations']} | {ex.iterations} |",
        f"| states | {PAPER['n_states']} | {ex.n_states} |",
        f"| converged | yes | {_fmt(ex.converged)} ({ex.stop_text}) |",
        "",
    ]
    lines += ["## Extraction", "", *image("iterations.png", "|Q| and remaining entropy")]
    lines += ["## Pushes", "", "| outcome | pushes |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in summary.outcomes.items()]
    lines += ["", *image("outcomes.png", "outcome of every push on the action grid")]
    push, gif = scene
    if push is not None:
        lines += ["## Scene", "", *image("frame.png", "rendered scene frame")]
    if push is not None and gif:
        a = dataset.actions[push]
        lines += [
            f"Push {push} (start position {a[0]}, speed {a[1]}, angle {a[2]}°), animated:",
            "",
            *image("push.gif", "animation of one push"),
        ]
    big = not drawn_in_full(min(n_states, config.report.max_drawn_states))
    reading = (
        "Moore reading (the seed paper's Fig. 2): each state shows the outputs with which it is "
        "entered, each edge " + ("its p" if big else "the box of input symbols that take it")
        if config.report.automaton == "moore"
        else "Mealy reading: each edge shows "
        + (
            f"its commonest output and p, where p is at least {LABELLED_BIG:g} and the edge "
            f"was seen {LABEL_COUNT} times or more; of each state's leaving edges the picture "
            f"draws the {MAIN_EDGES} strongest taking at least {MAIN_SHARE:g}, and machine.dot "
            "has every edge "
            "with its input symbols"
            if big
            else "output: input symbols"
        )
    )
    lines += [
        "## Automaton",
        "",
        f"{n_states} states; {_start_text(starts)}. {reading} "
        f"(`[report] automaton`). Input symbols are written by their parts: "
        f"{symbols_key(config.encoding, config.push)}. Edge width, opacity and the p written on "
        f"an edge q → q′ are {EDGE_SHARE}, the share of the events leaving q that go to q′; ↺ "
        "under a state is "
        "its self-loop's p(q|q). Graphviz source: "
        "`machine.dot`; the states' descriptions, poses and statistics: `states.json`; reload "
        "the machine with `cx.Machine.from_json`.",
        "",
        *image("machine.png", "automaton"),
    ]
    lines += _states_table(infos, config.report.max_drawn_states)
    if "gallery.png" in figs:
        lines += ["## State gallery", "", *image("gallery.png", "state gallery")]
    forecast_figs = [f for f in figs if f.startswith("forecast_")]
    if forecast_figs:
        lines += [
            "## Forecasts of held-out pushes",
            "",
            "The best, median and worst held-out push by the machine's open-loop log-likelihood "
            "per step, each predicted by the machine of the fold that held it out: label rows "
            "(one step = from the observed state, open loop = from the first pose only) and the "
            "tilt θ, predicted as the expected tilt of the states the machine believes in.",
            "",
        ]
        for f in forecast_figs:
            lines += image(f, f"forecast, {f[9:-4]} held-out push")
    lines += evaluation_markdown(config, ev, inp.rows)
    if any(r.split != "pushes" for r in inp.rows) or any(r.method in LOOKUPS for r in inp.rows):
        lines += ["", *split_tables_markdown(inp.rows, ev, learning_seconds(rd, ev))]
    if has_peers(inp.rows):  # [compare]: the peers' table (experiments.report.compare)
        lines += ["", "## Peers", "", compare_markdown(inp.rows, timings=timings)]
    lines += ["", "## Input encoding", "", _encoding_text(config, ev, inp.rows), ""]
    if config.report.note:
        lines += [config.report.note.strip(), ""]
    lines += ["## Timings", "", "| stage | seconds |", "|---|---|"]
    # The summary's timings are the stages before this one: the report's own seconds are
    # known only after this page is written.
    for k in sorted(
        timings, key=lambda k: STAGE_ORDER.index(k) if k in STAGE_ORDER else len(STAGE_ORDER)
    ):
        lines.append(f"| {k} | {timings[k]:.1f} |")
    lines.append("| report | this page: in timings.json |")
    if inp.resumed:
        lines += ["", f"Resumed: {', '.join(inp.resumed)} reused from an earlier run."]
    versions = summary.package_versions
    lines += ["", "## Versions", "", ", ".join(f"{k} {v}" for k, v in versions.items()), ""]
    if notes:
        lines += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    lines += ["## Files", "", ", ".join(f"`{f}`" for f in files), ""]
    return "\n".join(lines)
