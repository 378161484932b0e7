"""cryssmex_jax: CrySSMEx (Jacobsson 2006) compiled with JAX (docs/cryssmex.md).

``Events`` (the event set) and ``ExtractConfig`` go into ``extract``, the one loop over
``init`` / ``step``; it returns an ``ExtractResult`` holding the extracted ``Machine``
(quantizer + sparse ``Transitions``, optional ``Normalizer``) and its ``IterationRecord``
history. ``forward`` is the one forward pass over ``Transitions`` (open loop, filtered on
outputs / observed states, one step, forecast); ``predict`` (-> ``PredictResult``) and
``action_uncertainty`` are built on it, both batched (one action is the batch of one).

Errors are ``ValueError`` subclasses with one-line messages: ``MachineError`` (a malformed
machine or machine file), ``InputError`` (a query the machine cannot answer: an unseen input
symbol, a vector float32 distances cannot represent). Where compiled programs are kept between
processes: ``cryssmex_jax.cache`` (docs/design/compile-cache.md).
"""

from cryssmex_jax._config import ExtractConfig
from cryssmex_jax._errors import InputError, MachineError
from cryssmex_jax._events import Events
from cryssmex_jax._extract import (
    ExtractContext,
    ExtractResult,
    ExtractState,
    IterationRecord,
    extract,
    init,
    step,
)
from cryssmex_jax._forward import Transitions, forward
from cryssmex_jax._machine import Machine
from cryssmex_jax._normalize import Normalizer
from cryssmex_jax._predict import PredictResult, action_uncertainty, predict

__all__ = [
    "Events",
    "ExtractConfig",
    "ExtractContext",
    "ExtractResult",
    "ExtractState",
    "InputError",
    "IterationRecord",
    "Machine",
    "MachineError",
    "Normalizer",
    "PredictResult",
    "Transitions",
    "action_uncertainty",
    "extract",
    "forward",
    "init",
    "predict",
    "step",
]
