"""The report stage: figures (``figures``), the automaton drawn (``automaton``), report.md and
summary.json (``markdown``)."""

from experiments.report.automaton import draw_machine, draw_machine_summary, machine_edges
from experiments.report.figures import plot_iterations, plot_outcomes
from experiments.report.markdown import (
    PAPER,
    REPORT_FILES,
    ReportInputs,
    package_versions,
    write_report,
)

__all__ = [
    "PAPER",
    "REPORT_FILES",
    "ReportInputs",
    "draw_machine",
    "draw_machine_summary",
    "machine_edges",
    "package_versions",
    "plot_iterations",
    "plot_outcomes",
    "write_report",
]
