"""Report figures: the per-iteration plot and the outcome of every push on the action grid, and
:func:`save_figure`, the one way a report figure is written (fixed pixel size, no dates)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments import _io

__all__ = [
    "OUTCOME_COLOURS",
    "Figure",
    "caption",
    "plot_iterations",
    "plot_outcomes",
    "pyplot",
    "save_figure",
]

OUTCOME_COLOURS = ("#bbbbbb", "#4c72b0", "#dd8452", "#c44e52")  # no contact, slid, tilted, flipped


def pyplot():
    """matplotlib.pyplot on the Agg backend (imported on first use: heavy, and the backend must be
    chosen before pyplot loads)."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def plot_iterations(history: Sequence[cx.IterationRecord], path: Path, dpi: int = 110) -> Figure:
    """|Q| and remaining entropy (Σ n·H_Y + Σ n·H_Q) per extraction iteration (cryssmex.md §4)."""
    plt = pyplot()
    it = [int(r.iteration) for r in history]
    q = [int(r.n_states) for r in history]
    hy = [float(r.sum_n_HY) for r in history]
    hq = [float(r.sum_n_HQ) for r in history]
    fig, ax = plt.subplots(figsize=(7, 3.6), dpi=dpi)
    ax.plot(it, q, "o-", color="#4c72b0", ms=3, label="|Q|")
    ax.set_xlabel("extraction iteration (count)")
    ax.set_ylabel("states |Q| (count)", color="#4c72b0")
    ax2 = ax.twinx()
    ax2.plot(it, hy, "s--", color="#dd8452", ms=3, label="Σ n·H_Y")
    ax2.plot(it, hq, "^:", color="#55a868", ms=3, label="Σ n·H_Q")
    ax2.set_ylabel("remaining entropy (event-weighted, nats)")
    lines = ax.get_lines() + ax2.get_lines()
    ax.legend(lines, [str(ln.get_label()) for ln in lines], loc="upper left", fontsize=8)
    ax.set_title("CrySSMEx extraction")
    fig.tight_layout()
    record = save_figure(fig, path)
    plt.close(fig)
    return record


def plot_outcomes(dataset: mp.Dataset, path: Path, dpi: int = 110) -> Figure:
    """Outcome class of every simulated push on the grid: start position x angle, a panel per speed."""
    plt = pyplot()
    from matplotlib.colors import ListedColormap  # lazy: matplotlib is heavy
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
        ax.set_title(f"speed {s} ({mp.SPEED_NAMES[s]})")
        ax.set_xlabel("push angle Θ (deg)")
        ax.axhline(8.5, color="k", lw=0.5)
    axes[0].set_yticks(range(18))
    axes[0].set_yticklabels(
        [f"{p} {('F', 'B')[p // 9]}{'LCT'[(p % 9) // 3]}{'lmr'[p % 3]}" for p in range(18)],
        fontsize=6,
    )
    axes[0].set_ylabel("start position")
    handles = [Patch(color=c, label=n) for c, n in zip(OUTCOME_COLOURS, mp.OUTCOMES, strict=True)]
    handles.append(Patch(facecolor="white", edgecolor="k", label="not simulated"))
    fig.legend(handles=handles, loc="lower center", ncol=5, fontsize=8)
    fig.text(0.01, 0.01, "positions: F/B front/back, L/C/T height, l/m/r side", fontsize=7)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    record = save_figure(fig, path)
    plt.close(fig)
    return record


@dataclasses.dataclass(frozen=True)
class Figure:
    """A figure file of the report: name in the run directory, size in pixels, one-line caption
    (what to read from it)."""

    file: str
    width: int
    height: int
    caption: str = ""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def save_figure(fig, path: Path, *, fmt: str = "png") -> Figure:
    """Write a matplotlib figure atomically at its own size (no tight bounding box, so the pixel
    size is figsize x dpi) and without dates (same figure -> same bytes); -> its Figure record."""
    import matplotlib

    path = Path(path)
    meta = {"Date": None} if fmt == "svg" else {}
    with matplotlib.rc_context({"svg.hashsalt": "polyflap-report", "svg.fonttype": "none"}):
        _io.write_with(path, lambda p: fig.savefig(p, format=fmt, metadata=meta))
    w, h = fig.canvas.get_width_height()
    return Figure(path.name, int(w), int(h))


def caption(fig: Figure, text: str) -> Figure:
    """``fig`` with its one-line caption."""
    return dataclasses.replace(fig, caption=text)
