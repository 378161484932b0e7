"""The report stage: summary.json, report.md, the figures, the scene, machine.dot.

``write_report`` draws (``experiments.report.figures``, ``experiments.report.automaton``,
``mjx_polyflap.render_frame`` / ``render_animation``) and writes the Markdown report beside the
paper's numbers and the run's ``summary.json``.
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
from experiments.config import ExperimentConfig, config_to_dict
from experiments.evaluate import METHOD_MACHINE, PROB_FLOOR, EvalRow
from experiments.events import resting_state
from experiments.records import EventsRecord, ExtractionRecord
from experiments.report.automaton import draw_machine, draw_machine_summary, edge_counts, render_svg
from experiments.report.figures import plot_iterations, plot_outcomes
from experiments.rundir import RunDir

__all__ = ["PAPER", "REPORT_FILES", "ReportInputs", "package_versions", "write_report"]

# The seed paper's extraction: 90 actions -> converged after 45 iterations with 74 states.
PAPER = {"n_actions": 90, "iterations": 45, "n_states": 74, "converged": True}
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
# What a report-only config change removes so that the report is redone.
REPORT_FILES = ("summary.json", "report.md")
STAGE_ORDER = ("simulate", "events", "extract", "evaluate", "report")


@dataclasses.dataclass(frozen=True)
class ReportInputs:
    """What the report stage reads from the earlier stages."""

    dataset: mp.Dataset
    machine: cx.Machine
    events: EventsRecord
    extraction: ExtractionRecord
    rows: tuple[EvalRow, ...]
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
        return f"{v:.{digits}f}"
    return str(v)


def _encoding_text(config: ExperimentConfig, ev: EventsRecord, rows: Sequence[EvalRow]) -> str:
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
    n_obs, one = ev.n_inputs_observed, ev.n_symbols_in_one_push_only
    lines = [
        f"Input symbol = enumeration of ({', '.join(parts) or 'nothing'}); alphabet size "
        f"{ev.n_input_symbols}, {n_obs} symbols observed in the training pushes, "
        f"{one} of them ({100.0 * one / max(n_obs, 1):.0f} %) in one push only, "
        f"{ev.mean_pushes_per_symbol:.2f} pushes per symbol on average.",
        "",
    ]
    held = [r for r in rows if r.method == METHOD_MACHINE]
    unseen = held[0].unseen_input_fraction if held else None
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


def write_report(config: ExperimentConfig, rd: RunDir, inp: ReportInputs) -> tuple[list[str], bool]:
    """Write summary.json, report.md, the figures and machine.dot; returns (files, reused)."""
    if rd.exists(*REPORT_FILES):
        return list(rd.read_json("summary.json")["files"]), True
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
    plot_iterations(inp.extraction.history, rd / "iterations.png", rep.dpi)
    plot_outcomes(inp.dataset, rd / "outcomes.png", rep.dpi)
    files += ["iterations.png", "outcomes.png"]
    scene = _render_scene(config, rd, inp.dataset, files, notes)
    initial, n_states = _draw_automaton(config, rd, inp.machine, inp.dataset, files)
    summary = _summary(config, rd, inp, notes)
    files += ["summary.json", "report.md"]
    summary["files"] = files
    text = _markdown(config, rd, inp, summary, files, scene, initial, n_states)
    rd.write_text("report.md", text)
    rd.write_json("summary.json", summary)
    return files, False


def _render_scene(
    config: ExperimentConfig, rd: RunDir, dataset: mp.Dataset, files: list[str], notes: list[str]
) -> tuple[int | None, bool]:
    """frame.png (and push.gif) of push ``report.frame_push``; returns (that push or None, gif)."""
    rep = config.report
    if not (rep.render_frame and len(dataset.actions)):
        return None, False
    i = min(rep.frame_push, len(dataset.actions) - 1)
    f = (
        int(dataset.length[i])
        if rep.frame_index < 0
        else min(rep.frame_index, int(dataset.length[i]))
    )
    try:
        rd.write_with("frame.png", lambda p: mp.render_frame(config.sim_config(), dataset, i, f, p))
    except Exception as e:  # rendering needs an OpenGL context; the report says why it is absent
        notes.append(f"scene frame not rendered: {type(e).__name__}: {e}")
        return None, False
    files.append("frame.png")
    if not rep.animation:
        return i, False
    fps = 1.0 / config.push.sample_period  # one frame per record, played in real time
    rd.write_with(
        "push.gif", lambda p: mp.render_animation(config.sim_config(), dataset, i, p, fps=fps)
    )
    files.append("push.gif")
    return i, True


def _draw_automaton(
    config: ExperimentConfig, rd: RunDir, machine: cx.Machine, dataset: mp.Dataset, files: list[str]
) -> tuple[int, int]:
    """machine.dot (+ .svg), machine.png (+ machine_top.png); returns (initial state, |Q|)."""
    rep = config.report
    # Initial state = the quantized resting pose (first frame of the first push).
    start = resting_state(dataset, config.events)  # raw units: the machine holds its normaliser
    initial = int(np.asarray(machine.quantize(start[None, :]))[0])
    rd.write_text("machine.dot", machine.to_dot(kind=rep.automaton))
    files.append("machine.dot")
    if render_svg(rd / "machine.dot") is not None:
        files.append("machine.svg")
    n_states = int(machine.n_states)
    n_edges = len(edge_counts(machine))
    if n_states <= rep.max_drawn_states and n_edges <= 4 * rep.max_drawn_states:
        draw_machine(machine, rd / "machine.png", initial=initial, dpi=rep.dpi)
        files.append("machine.png")
        return initial, n_states
    draw_machine_summary(machine, config.events, rd / "machine.png", initial=initial, dpi=rep.dpi)
    t = machine.transitions
    visits = np.bincount(
        np.asarray(t.q, np.int64), weights=np.asarray(t.count, np.float64), minlength=n_states
    )
    top = sorted(np.argsort(-visits, kind="stable")[: min(8, rep.max_drawn_states)].tolist())
    if initial not in top:
        top = sorted([initial, *top[:-1]])
    draw_machine(
        machine,
        rd / "machine_top.png",
        initial=initial,
        states=top,
        dpi=rep.dpi,
        counts_only=True,
        title=f"the {len(top)} most visited of {n_states} states (arrows: number of events)",
    )
    files += ["machine.png", "machine_top.png"]
    return initial, n_states


def _summary(
    config: ExperimentConfig, rd: RunDir, inp: ReportInputs, notes: list[str]
) -> dict[str, Any]:
    """summary.json's content (without ``files``)."""
    ev, ex, dataset = inp.events, inp.extraction, inp.dataset
    outcome_counts = collections.Counter(int(o) for o in np.asarray(dataset.outcome))
    return {
        "name": config.name,
        "description": config.description,
        "n_actions": len(dataset.actions),
        "n_train_pushes": ev.n_train_pushes,
        "n_held_out_pushes": ev.n_held_out_pushes,
        "n_events": ev.n_events,
        "n_inputs": ev.n_inputs_observed,
        "n_input_symbols": ev.n_input_symbols,
        "n_symbols_in_one_push_only": ev.n_symbols_in_one_push_only,
        "n_outputs": ex.n_outputs,
        "iterations": ex.iterations,
        "n_states": ex.n_states,
        "converged": ex.converged,
        "stop_reason": ex.stop_reason,
        "outcomes": {mp.OUTCOMES[k]: outcome_counts.get(k, 0) for k in range(len(mp.OUTCOMES))},
        "evaluation": [r.to_dict() for r in inp.rows],
        "timings": dict(rd.timings),
        "resumed_stages": list(inp.resumed),
        "package_versions": package_versions(),
        "dataset_hash": ev.dataset_hash,
        "paper": PAPER,
        "config": config_to_dict(config),
        "notes": notes,
    }


def _markdown(
    config: ExperimentConfig,
    rd: RunDir,
    inp: ReportInputs,
    summary: dict[str, Any],
    files: list[str],
    scene: tuple[int | None, bool],
    initial: int,
    n_states: int,
) -> str:
    ev, ex, dataset = inp.events, inp.extraction, inp.dataset
    timings, notes = rd.timings, summary["notes"]
    lines = [f"# {config.name}", "", config.description, ""]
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
        f"| converged (deterministic) | yes | {_fmt(ex.converged)} ({ex.stop_reason}) |",
        "",
    ]
    lines += ["## Extraction", "", "![|Q| and remaining entropy per iteration](iterations.png)", ""]
    lines += ["## Pushes", "", "| outcome | pushes |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in summary["outcomes"].items()]
    lines += ["", "![outcome of every push on the action grid](outcomes.png)", ""]
    push, gif = scene
    if push is not None:
        lines += ["## Scene", "", "![rendered scene frame](frame.png)", ""]
    if push is not None and gif:
        a = dataset.actions[push]
        lines += [
            f"Push {push} (start position {a[0]}, speed {a[1]}, angle {a[2]}°), animated:",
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
    if "machine_top.png" in files:
        lines += ["![most visited states](machine_top.png)", ""]
    lines += [
        "## Held-out evaluation",
        "",
        f"{ev.n_held_out_pushes} held-out pushes (seeded split, fraction "
        f"{config.evaluation.held_out_fraction}), starting from the quantized first pose and "
        "feeding the input symbols. Accuracy: the most probable next output is the true one. "
        "Log-likelihood: mean ln max(p(true output), eps) per step with "
        f"eps = {PROB_FLOOR:g}; a step without mass (no observed transition, or "
        "an input symbol never seen) counts as wrong and scores ln eps.",
        "",
        "| method | accuracy | acc. (steps with mass) | log-lik./step | no-mass steps "
        "| unseen-symbol steps | states | steps |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in inp.rows:
        if r.error:
            lines.append(f"| {r.method} | {r.error} | | | | | | |")
            continue
        lines.append(
            f"| {r.method} | {_fmt(r.accuracy)} | {_fmt(r.accuracy_with_mass)} "
            f"| {_fmt(r.log_likelihood_per_step)} "
            f"| {_fmt(r.no_mass_fraction)} | {_fmt(r.unseen_input_fraction)} "
            f"| {_fmt(r.n_states)} | {_fmt(r.n_steps)} |"
        )
    lines += ["", "## Input encoding", "", _encoding_text(config, ev, inp.rows), ""]
    if config.report.note:
        lines += [config.report.note.strip(), ""]
    lines += ["## Timings", "", "| stage | seconds |", "|---|---|"]
    for k in sorted(
        timings, key=lambda k: STAGE_ORDER.index(k) if k in STAGE_ORDER else len(STAGE_ORDER)
    ):
        lines.append(f"| {k} | {timings[k]:.1f} |")
    if inp.resumed:
        lines += ["", f"Resumed: {', '.join(inp.resumed)} reused from an earlier run."]
    versions = summary["package_versions"]
    lines += ["", "## Versions", "", ", ".join(f"{k} {v}" for k, v in versions.items()), ""]
    if notes:
        lines += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    lines += ["## Files", "", ", ".join(f"`{f}`" for f in files), ""]
    return "\n".join(lines)
