"""Forecasts drawn against what happened.

For the held-out pushes of the k-fold evaluation, each scored by the machine of the fold that
held it out (``folds/<k>/machine.json``), with the same predictions the evaluation scores
(``experiments.evaluate.machine_predictions`` / ``baseline_predictions``, fallback included):
the best, median and worst push by the machine's open-loop log-likelihood per step (the
forecast of the whole push from its first pose) are drawn as

* aligned label rasters: the true y_t, the machine one step ahead (from the observed state) and
  open loop (from the first pose), persistence and Markov one step, Markov open loop; a dot
  marks steps where a method had no mass (its fallback is shown);
* the tilt θ over time: recorded, and predicted as the expectation of the state tilts
  (``StateInfo.tilt_rad``, the tilt of each state's mean pose) under the machine's one-step
  next-state distribution and under its open-loop belief.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

import cryssmex_jax as cx
import mjx_polyflap as mp
from experiments.config import ExperimentConfig
from experiments.evaluate import (
    BASE_MARKOV,
    BASE_PERSISTENCE,
    METHOD_MACHINE,
    MODE_NEXT_STATE,
    MODE_ONE_STEP,
    MODE_OPEN_LOOP,
    baseline_predictions,
    fold_data,
    machine_predictions,
    machine_table,
    score,
)
from experiments.records import EventsRecord
from experiments.report.figures import Figure, pyplot, save_figure
from experiments.report.states import describe_states

__all__ = ["LABEL_COLOURS", "PushForecast", "held_out_forecasts", "plot_forecast"]

# One colour per mp.LABELS entry (-1, +1, 0, -0.5, +0.5): tilts back, tilts over, no movement,
# moves backwards, moves forwards.
LABEL_COLOURS = ("#4c72b0", "#c44e52", "#e6e6e6", "#8172b3", "#55a868")
ROWS = (
    ("true y", None, None),
    ("CrySSMEx one step", METHOD_MACHINE, MODE_ONE_STEP),
    ("CrySSMEx open loop", METHOD_MACHINE, MODE_OPEN_LOOP),
    ("persistence one step", BASE_PERSISTENCE, MODE_ONE_STEP),
    ("Markov one step", BASE_MARKOV, MODE_ONE_STEP),
    ("Markov open loop", BASE_MARKOV, MODE_OPEN_LOOP),
)


@dataclasses.dataclass(frozen=True)
class PushForecast:
    """One held-out push drawn: rows [len(ROWS), T] label indices (row 0 the truth), no_mass
    [len(ROWS), T] bool, tilt [T+1] recorded θ (rad), tilt_one_step / tilt_open_loop [T]
    predicted θ after each step (NaN without mass)."""

    push: int
    fold: int
    rank: str
    log_likelihood: float
    accuracy: float
    rows: np.ndarray
    no_mass: np.ndarray
    tilt: np.ndarray
    tilt_one_step: np.ndarray
    tilt_open_loop: np.ndarray

    def summary(self) -> dict:
        return {
            "push": self.push,
            "fold": self.fold,
            "rank": self.rank,
            "open_loop_log_likelihood_per_step": self.log_likelihood,
            "open_loop_accuracy": self.accuracy,
        }


def _expect(probs: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Σ_q p(q) values[q] per row of probs [T, Q]; NaN where a row has no mass."""
    m = probs.sum(axis=1)
    e = probs @ values
    return np.where(m > 0, e / np.where(m > 0, m, 1.0), math.nan)


def held_out_forecasts(
    config: ExperimentConfig, run_dir: Path, dataset: mp.Dataset, record: EventsRecord
) -> list[PushForecast]:
    """The best, median and worst held-out push (fewer when fewer are held out; [] with
    ``folds = 0``), each with every row of :data:`ROWS` and the predicted tilt."""
    ev = config.evaluation
    candidates = []
    for k, held in enumerate(record.folds):
        held = np.asarray(held, np.int64)
        train_idx = np.setdiff1d(np.arange(len(dataset.actions)), held)
        raw = cx.Machine.from_json((run_dir / "folds" / str(k) / "machine.json").read_text())
        fd, _ = fold_data(dataset, config, train_idx, held)
        m = raw.with_normalizer(None)  # fd's sequences are normalised: predict in their units
        # the table's back-off rule, so the rasters show what the evaluation scored
        preds = machine_predictions(
            m,
            fd,
            horizons=ev.horizons,
            filter_outputs=ev.filter_outputs,
            backoff=ev.backoff,
            modes=(MODE_ONE_STEP, MODE_NEXT_STATE, MODE_OPEN_LOOP),
        ) + baseline_predictions(
            fd, horizons=ev.horizons, backoff=ev.backoff, modes=(MODE_ONE_STEP, MODE_OPEN_LOOP)
        )
        by = {(p.method, p.mode, p.horizon): p for p in preds}
        tilt_q = np.asarray([i.tilt_rad for i in describe_states(raw, dataset, config, train_idx)])
        x = fd.test.padded_inputs()
        # Λ(s_0) of each push, one quantize call
        q_all = np.asarray(m.quantize(np.stack([s[0] for s in fd.test.states])), np.int64)
        b0 = np.zeros((len(held), m.n_states))
        b0[np.arange(len(held)), q_all] = 1.0
        # the same backed-off table as the open-loop row, so curve and raster agree
        table = machine_table(m, fd, ev.backoff)
        _, open_states, _ = cx.forward(table, b0, x, n_outputs=fd.n_outputs)
        nxt = by[(METHOD_MACHINE, MODE_NEXT_STATE, None)].probs
        ol = by[(METHOD_MACHINE, MODE_OPEN_LOOP, None)]
        for b, i in enumerate(held):
            t_len = len(fd.test.inputs[b])
            has = ol.probs[b : b + 1].sum(axis=2) > 0
            filled = np.where(has[..., None], ol.probs[b : b + 1], ol.fallback[b : b + 1])
            s = score(filled, ol.targets[b : b + 1])
            rows = np.full((len(ROWS), t_len), -1, np.int64)
            no_mass = np.zeros((len(ROWS), t_len), bool)
            rows[0] = fd.test.outputs[b]
            for r, (_, method, mode) in enumerate(ROWS[1:], start=1):
                p = by[(method, mode, None)]
                pr = p.probs[b, :t_len]
                mass = pr.sum(axis=1) > 0
                rows[r] = np.argmax(np.where(mass[:, None], pr, p.fallback[b, :t_len]), axis=1)
                no_mass[r] = ~mass
            candidates.append(
                PushForecast(
                    push=int(i),
                    fold=k,
                    rank="",
                    log_likelihood=float(s.log_likelihood_per_step),
                    accuracy=float(s.accuracy),
                    rows=rows,
                    no_mass=no_mass,
                    tilt=np.asarray(dataset.tilt[i, : t_len + 1], np.float64),
                    tilt_one_step=_expect(nxt[b, :t_len], tilt_q),
                    tilt_open_loop=_expect(open_states[b, :t_len], tilt_q),
                )
            )
    if not candidates:
        return []
    order = sorted(candidates, key=lambda c: (-c.log_likelihood, c.push))
    picks = [("best", 0), ("median", (len(order) - 1) // 2), ("worst", len(order) - 1)]
    out, seen = [], set()
    for name, j in picks:
        if j not in seen:
            seen.add(j)
            out.append(dataclasses.replace(order[j], rank=name))
    return out


def plot_forecast(
    fc: PushForecast, dataset: mp.Dataset, period: float, path: Path, dpi: int
) -> Figure:
    """Label rasters over the tilt θ for one held-out push (module docstring)."""
    plt = pyplot()
    from matplotlib.colors import ListedColormap  # lazy: matplotlib is heavy
    from matplotlib.patches import Patch

    t_len = fc.rows.shape[1]
    fig, (ax, ax2) = plt.subplots(
        2, 1, figsize=(9.0, 5.6), dpi=dpi, sharex=True, gridspec_kw={"height_ratios": [1.1, 1]}
    )
    cmap = ListedColormap(LABEL_COLOURS).with_extremes(bad="white")
    grid = np.ma.masked_less(fc.rows.astype(np.float64), 0)
    ax.imshow(
        grid,
        cmap=cmap,
        vmin=-0.5,
        vmax=len(LABEL_COLOURS) - 0.5,
        aspect="auto",
        interpolation="nearest",
        extent=(0.5 * period, (t_len + 0.5) * period, len(ROWS) - 0.5, -0.5),
    )
    rr, tt = np.nonzero(fc.no_mass)
    ax.scatter((tt + 1) * period, rr, s=4, c="k", marker="o", lw=0)
    ax.set_yticks(range(len(ROWS)))
    ax.set_yticklabels([r[0] for r in ROWS], fontsize=7)
    ax.set_ylabel("method")
    handles = [Patch(color=c, label=n) for c, n in zip(LABEL_COLOURS, mp.LABEL_NAMES, strict=True)]
    handles.append(Patch(color="k", label="• no mass (fallback shown)"))
    ax.legend(handles=handles, fontsize=6, ncol=6, loc="lower center", bbox_to_anchor=(0.5, 1.0))
    a = dataset.actions[fc.push]
    t = np.arange(len(fc.tilt)) * period
    ax2.plot(t, fc.tilt, "k-", lw=1.6, label="recorded θ")
    steps = np.arange(1, t_len + 1) * period
    ax2.plot(steps, fc.tilt_one_step, "-", color="#dd8452", lw=1.1, label="CrySSMEx one step")
    ax2.plot(steps, fc.tilt_open_loop, "--", color="#4c72b0", lw=1.1, label="CrySSMEx open loop")
    ax2.set_xlabel("time since the push started (s)")
    ax2.set_ylabel("tilt θ (rad)")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=7, loc="best")
    fig.suptitle(
        f"{fc.rank} held-out push: push {fc.push} (start {a[0]}, speed {a[1]}, angle {a[2]}°, "
        f"fold {fc.fold}), open-loop log-lik. {fc.log_likelihood:.2f}/step, "
        f"accuracy {fc.accuracy:.2f}",
        fontsize=9,
    )
    fig.tight_layout()
    record = save_figure(fig, path)
    plt.close(fig)
    return record


def forecast_caption(fc: PushForecast) -> str:
    """One line: what to read from the figure."""
    return (
        f"The {fc.rank} held-out push (push {fc.push}): rows of predicted labels against the "
        "true y_t (top row), and below the recorded tilt θ against the tilt of the states the "
        "machine predicts; where the rows or the dashed line part from the truth, the machine "
        "lost the push."
    )


def plot_forecasts(
    forecasts: Sequence[PushForecast], dataset: mp.Dataset, period: float, rd_path: Path, dpi: int
) -> list[Figure]:
    """forecast_<rank>.png for each of ``forecasts``, captioned."""
    return [
        dataclasses.replace(
            plot_forecast(fc, dataset, period, rd_path / f"forecast_{fc.rank}.png", dpi),
            caption=forecast_caption(fc),
        )
        for fc in forecasts
    ]
