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
from experiments.evaluate import (
    METHOD_MACHINE,
    PAIRED_TEST,
    PROB_FLOOR,
    EvalRecord,
    Stat,
    legacy_row,
)
from experiments.events import resting_state
from experiments.records import EventsRecord, ExtractionRecord
from experiments.report.automaton import draw_machine, draw_machine_summary, edge_counts, render_svg
from experiments.report.compare import compare_markdown, has_peers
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
        return f"{v:.{digits}f}"
    return str(v)


def _encoding_text(config: ExperimentConfig, ev: EventsRecord, rows: Sequence[EvalRecord]) -> str:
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
    held = legacy_row(rows, METHOD_MACHINE)
    unseen = held.unseen_input_fraction if held is not None else None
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


def _pm(s: Stat) -> str:
    if math.isnan(s.mean):
        return "–"
    return f"{s.mean:.3f}" if math.isnan(s.sd) else f"{s.mean:.3f} ± {s.sd:.3f}"


def _p(name: str, p: float) -> str:
    return "" if not name else f"{name}: {_fmt(p, 3) if p >= 1e-3 else f'{p:.1e}'}"


def evaluation_markdown(
    config: ExperimentConfig, ev: EventsRecord, records: Sequence[EvalRecord]
) -> list[str]:
    """The report's one evaluation table (evaluation.json's records, one row each)."""
    k = config.evaluation.folds
    lines = ["## Evaluation", ""]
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
            "*outcome* the push's outcome class before the push. Accuracy: the most probable "
            "target is the true one. Log-likelihood: mean ln max(p(true), eps) per step, "
            f"eps = {PROB_FLOOR:g}. A step where a method has no mass (unseen (state, symbol) or "
            "symbol) gets the per-symbol distribution of training, else the majority, for every "
            "method alike; *no-mass* is the fraction of such steps before that fallback, *common* "
            "scores only the steps where every method of the mode has mass. p: "
            f"{PAIRED_TEST} against the best baseline of the mode in that metric.",
            "",
        ]
    else:
        lines += ["`[evaluation] folds = 0`: no held-out evaluation, only the training fit.", ""]
    lines += [
        "| mode | method | accuracy | acc. (common steps) | log-lik./step "
        "| no-mass | p accuracy | p log-lik. | states |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        name = f"**{r.method}**" if not r.baseline else r.method
        lines.append(
            f"| {r.label} | {name} | {_pm(r.accuracy)} | {_pm(r.accuracy_common)} "
            f"| {_pm(r.log_likelihood)} | {_fmt(r.no_mass_fraction.mean)} "
            f"| {_p(r.versus_accuracy, r.p_accuracy)} "
            f"| {_p(r.versus_log_likelihood, r.p_log_likelihood)} "
            f"| {_fmt(r.n_states.mean, 1)} |"
        )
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
    lines += evaluation_markdown(config, ev, inp.rows)
    if has_peers(inp.rows):  # [compare]: the peers' table (issue 11; experiments.report.compare)
        lines += ["", "## Peers", "", compare_markdown(inp.rows, timings=timings)]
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
