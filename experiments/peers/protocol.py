"""The protocol every peer follows: learned on a fold's training pushes, it predicts the fold's
test pushes as ``experiments.evaluate.Prediction`` rows in every evaluation mode it has.

A :class:`Peer` is the recipe (its settings from ``[compare]``); ``fit`` learns it and returns a
:class:`Fitted`, whose ``predict`` gives the rows. ``inner`` is the inner split of the training
pushes (``evaluate.inner_fold``: its ``train`` the fit part, its ``test`` the selection part):
a peer chooses its own settings there and brings its prediction of the selection part as each
row's ``inner``, which chooses the smoothing weight as for every method. The test pushes never
choose anything.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

from experiments.evaluate import FoldData, Prediction

__all__ = ["Fitted", "Peer"]


@runtime_checkable
class Fitted(Protocol):
    """A peer learned on one fold's training pushes.

    size: its parameters (a network) or states (an automaton); learn_seconds: host wall time of
    its learning (selection on the inner split included).
    """

    @property
    def size(self) -> int: ...

    @property
    def learn_seconds(self) -> float: ...

    def predict(
        self,
        test: FoldData,
        *,
        horizons: Sequence[int],
        filter_outputs: bool,
        backoff: str,
        outcome: str = "final_state",
    ) -> list[Prediction]:
        """Rows of ``test``'s test pushes (its training side must be the one it was fit on);
        ``outcome``: the ``[evaluation] outcome`` readout, for a peer whose outcome is read off a
        state-based open loop (``evaluate.outcome``)."""
        ...


@runtime_checkable
class Peer(Protocol):
    """A learner beside the machine: ``key`` is its stable identifier (the rows' method, the JSON
    key), ``label`` its display name (``experiments.peers.PEERS`` owns both)."""

    key: str
    label: str

    def fit(self, train: FoldData, *, inner: FoldData | None, seed: int) -> Fitted: ...
