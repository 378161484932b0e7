"""Row builders every peer shares: the forecast / open-loop rows of per-start forecasts, the
outcome row with the shared fallback, and a fold's training side beside another's test side."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from experiments.evaluate import (
    MODE_FORECAST,
    MODE_OPEN_LOOP,
    MODE_OUTCOME,
    FoldData,
    Prediction,
    _outcome_fallback,
)

__all__ = ["forecast_predictions", "outcome_prediction", "with_test"]


def with_test(train: FoldData, test: FoldData) -> FoldData:
    """``train``'s training side with ``test``'s test side (the same object when both agree)."""
    if test is train:
        return train
    return dataclasses.replace(
        train, test=test.test, outcome_test=test.outcome_test, actions_test=test.actions_test
    )


def forecast_predictions(
    method: str,
    fc: np.ndarray,
    fb_rows: np.ndarray,
    ys_rows: np.ndarray,
    kk: np.ndarray,
    horizons: Sequence[int],
    n_states: int,
    details: tuple[tuple[str, float], ...],
) -> list[Prediction]:
    """Forecast rows [R, T, Y] (row = (push, start k)) -> forecast h / to end / open loop rows."""
    n_t = fc.shape[1]
    preds = []
    for h in (*horizons, None):
        if h is None:
            preds.append(
                Prediction(method, MODE_FORECAST, None, fc, fb_rows, ys_rows, n_states, details)
            )
        elif h <= n_t:
            cut = slice(h - 1, h)
            preds.append(
                Prediction(
                    method,
                    MODE_FORECAST,
                    h,
                    fc[:, cut],
                    fb_rows[:, cut],
                    ys_rows[:, cut],
                    n_states,
                    details,
                )
            )
    first = kk == 0
    preds.append(
        Prediction(
            method,
            MODE_OPEN_LOOP,
            None,
            fc[first],
            fb_rows[first],
            ys_rows[first],
            n_states,
            details,
        )
    )
    return preds


def outcome_prediction(method: str, po: np.ndarray, fd: FoldData, size, details) -> Prediction:
    """The outcome-mode row of a peer: ``po`` [B, n_outcomes] per test push, the shared
    outcome fallback where it has no mass."""
    return Prediction(
        method,
        MODE_OUTCOME,
        None,
        po[:, None, :],
        _outcome_fallback(fd)[:, None, :],
        fd.outcome_test[:, None],
        size,
        details,
    )
