"""The peers on the same folds as the machine: AALpy's IOAlergia (``ioalergia``) and a recurrent
network (``lstm``, ``gru``), each learned on a fold's training pushes and turned into
``experiments.evaluate.Prediction`` rows of every evaluation mode it has, filled by the same
fallback and scored by the same scorer as the machine.

* :mod:`~experiments.peers.protocol`: what a peer is (``fit`` -> ``Fitted.predict``).
* :mod:`~experiments.peers.registry`: :data:`PEERS`, the one table of keys (the rows' method and
  the JSON keys), display labels and optional extras.
* :mod:`~experiments.peers.ioalergia` (with :mod:`~experiments.peers.aalpy`, the AALpy adapter)
  and :mod:`~experiments.peers.recurrent` (with :mod:`~experiments.peers.network`, the flax
  network): the peers.

Learning times (``learn_seconds`` / ``train_seconds`` in the details) are wall-clock host
timers: the only fields of ``scores.json`` that differ between two runs of the same config.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from experiments.evaluate import FoldData, Prediction, inner_fold, inner_positions
from experiments.peers.ioalergia import ENCODINGS, ioalergia_predictions, peer_symbols
from experiments.peers.protocol import Fitted, Peer
from experiments.peers.recurrent import recurrent_predictions, to_push_sequences
from experiments.peers.registry import PEERS, PeerSpec, Registry

if TYPE_CHECKING:
    from experiments.config import ExperimentConfig

__all__ = [
    "ENCODINGS",
    "PEERS",
    "Fitted",
    "Peer",
    "PeerSpec",
    "Registry",
    "ioalergia_predictions",
    "peer_predictions",
    "peer_symbols",
    "recurrent_predictions",
    "to_push_sequences",
]


def peer_predictions(config: ExperimentConfig, fd: FoldData) -> list[Prediction]:
    """Every peer row ``config``'s ``[compare]`` asks for on one fold, in ``PEERS`` order: each
    peer fitted on the fold's training pushes with the fold's inner split (``inner_positions``:
    drawn as the fold's split kind draws it, ``[compare] selection_fraction`` of the pushes,
    seeded by ``[evaluation] seed``), then predicting the test pushes with
    ``[evaluation]``'s horizons, output filtering, back-off and outcome readout. No ``[compare]``:
    no rows."""
    cfg, ev = config.compare, config.evaluation
    if cfg is None:
        return []
    inner = inner_fold(fd, *inner_positions(fd, cfg.selection_fraction, ev.seed))
    preds: list[Prediction] = []
    for key in cfg.peer_keys:
        fitted = PEERS[key].build(cfg).fit(fd, inner=inner, seed=ev.seed)
        preds += fitted.predict(
            fd,
            horizons=ev.horizons,
            filter_outputs=ev.filter_outputs,
            backoff=ev.backoff,
            outcome=ev.outcome,
        )
    return preds
