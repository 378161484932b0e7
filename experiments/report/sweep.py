"""sweep.md: the table across a sweep's runs (``experiments.sweep`` runs them and writes it).

:func:`sweep_table` is the one table of a sweep (``sweep.md`` and ``docs/results.md`` show it);
its columns depend on the sweep's ``stages`` (and ``aggregate``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from experiments.config import run_description

if TYPE_CHECKING:
    from experiments.sweep import Sweep

__all__ = ["short_value", "sweep_markdown", "sweep_table"]


def sweep_table(sweep: Sweep, rows: Sequence[dict[str, Any]]) -> str:
    """The table of `sweep` over its sweep.json `rows`: one line per run; with stages =
    "extract" and ``aggregate`` the table over the aggregated key first, then every run."""
    if sweep.stages != "extract":
        return _table_all(sweep, rows)
    table = _table_extract(sweep, rows)
    if sweep.aggregate is not None:
        table = _table_aggregate(sweep, rows) + "\n\nEvery run:\n\n" + table
    return table


def sweep_markdown(
    sweep: Sweep, rows: Sequence[dict[str, Any]], *, seconds: float | None = None
) -> str:
    """sweep.md: title, description, (stages = "extract": what ran and this invocation's
    `seconds`) and :func:`sweep_table`."""
    head = f"# sweep {sweep.base.name}\n\n{run_description(sweep.base)}\n\n"
    if sweep.stages == "extract":
        head += (
            f"Extraction from all pushes of each sample (stages = extract). "
            f"{len(rows)} runs; this invocation took {seconds:.0f} s "
            "(runs resumed from disk take no time).\n\n"
        )
    return f"{head}{sweep_table(sweep, rows)}\n"


def short_value(v: Any) -> str:
    """A swept value as a table cell and a run label: JSON without quotes or spaces."""
    return json.dumps(v).strip('"').replace(" ", "")


def _table_all(sweep: Sweep, rows: Sequence[dict[str, Any]]) -> str:
    """One line per combination of a stages = "all" sweep: the machine's held-out fold means
    open loop and one step (reset to the observed pose), the baselines' open loop."""
    cols = [
        "run",
        *sweep.keys,
        "input symbols",
        "input symbols observed",
        "symbols in 1 push",
        "iterations",
        "states",
        "converged",
        "open-loop acc.",
        "per-input acc.",
        "majority acc.",
        "unseen-symbol steps",
        "open-loop log-lik.",
        "one-step acc.",
        "one-step no-mass",
    ]
    body = []
    for r in rows:
        vals = [
            r["run"],
            *[short_value(r[k]) for k in sweep.keys],
            r["n_input_symbols"],
            r["n_inputs"],
            f"{100 * r['one_push_fraction']:.0f} %",
            r["iterations"],
            r["n_states"],
            "yes" if r["converged"] else f"no ({r['stop_reason']})",
            _f(r["accuracy"]),
            _f(r["per_input_accuracy"]),
            _f(r["majority_accuracy"]),
            _f(r["unseen_input_fraction"]),
            _f(r["log_likelihood_per_step"]),
            _f(r.get("one_step_accuracy")),
            _f(r.get("one_step_no_mass_fraction")),
        ]
        body.append(vals)
    return _markdown_table(cols, body)


def _markdown_table(cols: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A Markdown table: the header ``cols``, then one line per row of values (``str`` of each),
    with any ``|`` in a cell escaped so that every line has the delimiter row's cells."""

    def line(vals: Sequence[Any]) -> str:
        return "| " + " | ".join(str(v).replace("|", "\\|") for v in vals) + " |"

    lines = [line(cols), "|" + "---|" * len(cols)]
    lines += [line(vals) for vals in rows]
    return "\n".join(lines)


def _f(v: Any) -> str:
    return "–" if v is None else f"{v:.3f}"


def _f1(v: float | None) -> str:
    return "–" if v is None else f"{v:.1f}"


def _state_label(v: Any) -> str:
    if isinstance(v, list) and all(isinstance(c, str) for c in v):
        return "+".join(v)
    return short_value(v)


def _table_extract(sweep: Sweep, rows: Sequence[dict[str, Any]]) -> str:
    """One line per run of a stages = "extract" sweep."""
    cols = [
        "run",
        *sweep.keys,
        "events",
        "symbols seen",
        "converged",
        "iterations",
        "states",
        "s (first)",
        "s (warm)",
    ]
    body = []
    for r in rows:
        vals = [
            r["run"],
            *[_state_label(r[k]) for k in sweep.keys],
            r["n_events"],
            r["n_inputs"],
            "yes" if r["converged"] else f"no ({r['stop_reason']})",
            r["iterations"],
            r["n_states"],
            f"{r['extract_seconds']:.1f}",
            _f1(r.get("warm_seconds")),
        ]
        body.append(vals)
    return _markdown_table(cols, body)


def _table_aggregate(sweep: Sweep, rows: Sequence[dict[str, Any]]) -> str:
    """One line per combination of the keys other than ``sweep.aggregate``, over its values:
    converged k/n, accepted iterations and states as mean (min-max), mean extraction seconds,
    and the stop reasons of the runs that did not converge."""
    agg = sweep.aggregate
    keys = [k for k in sweep.keys if k != agg]
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(json.dumps([r[k] for k in keys]), []).append(r)
    cols = [*keys, "converged", "iterations", "states", "s (first)", "s (warm)", "other stops"]
    body = []
    for rs in groups.values():
        it = np.asarray([r["iterations"] for r in rs])
        st = np.asarray([r["n_states"] for r in rs])
        sec = np.asarray([r["extract_seconds"] for r in rs])
        warm = [r["warm_seconds"] for r in rs if "warm_seconds" in r]
        stops: dict[str, int] = {}
        for r in rs:
            if not r["converged"]:
                stops[r["stop_reason"]] = stops.get(r["stop_reason"], 0) + 1
        vals = [
            *[_state_label(rs[0][k]) for k in keys],
            f"{sum(r['converged'] for r in rs)}/{len(rs)}",
            f"{it.mean():.1f} ({it.min()}–{it.max()})",
            f"{st.mean():.1f} ({st.min()}–{st.max()})",
            f"{sec.mean():.1f}",
            _f1(float(np.mean(warm)) if warm else None),
            ", ".join(f"{k} {v}" for k, v in stops.items()) or "–",
        ]
        body.append(vals)
    return _markdown_table(cols, body)
