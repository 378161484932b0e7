"""cryssmex_jax: CrySSMEx (Jacobsson 2006) compiled with JAX.

``Events`` (the event set), ``ExtractConfig``, ``extract`` (the loop), and the
extracted ``Machine`` (quantizer + sparse transition counts).
"""

from cryssmex_jax import _predict
from cryssmex_jax._config import SPLIT_MODES, ExtractConfig
from cryssmex_jax._events import Events
from cryssmex_jax._extract import (
    STOP_REASONS,
    ExtractResult,
    IterationRecord,
    compiled_functions,
    extract,
)
from cryssmex_jax._machine import Machine, Transitions
from cryssmex_jax._predict import *  # noqa: F403  (prediction / uncertainty API)

__all__ = [
    "Events",
    "ExtractConfig",
    "ExtractResult",
    "IterationRecord",
    "Machine",
    "SPLIT_MODES",
    "STOP_REASONS",
    "Transitions",
    "compiled_functions",
    "extract",
    *_predict.__all__,
]
