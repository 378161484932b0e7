"""Every document the project writes. The report stage: what the states mean (``states``),
figures (``figures``), the automaton drawn (``automaton``), the state gallery (``gallery``),
held-out forecasts (``forecasts``), report.md and summary.json (``markdown``), report.html
(``html``). Beside it: the peers' table (``compare``), sweep.md (``sweep``), the CLI's end-of-run
text (``summary``), docs/results.md and docs/benchmarks.md (``results``)."""

from experiments.report.automaton import automaton_dot, draw_automaton, machine_edges
from experiments.report.figures import Figure, plot_iterations, plot_outcomes
from experiments.report.markdown import (
    PAPER,
    REPORT_FILES,
    ReportInputs,
    package_versions,
    write_report,
)
from experiments.report.states import StateInfo, describe_states

__all__ = [
    "PAPER",
    "REPORT_FILES",
    "Figure",
    "ReportInputs",
    "StateInfo",
    "automaton_dot",
    "describe_states",
    "draw_automaton",
    "machine_edges",
    "package_versions",
    "plot_iterations",
    "plot_outcomes",
    "write_report",
]
