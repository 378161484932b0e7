"""cryssmex_jax: CrySSMEx (Jacobsson 2006) compiled with JAX.

``Events`` (the event set), ``ExtractConfig``, ``extract`` (the loop), and the
extracted ``Machine`` (quantizer + sparse transition counts).
"""

from cryssmex_jax import _predict
from cryssmex_jax._config import MERGE_MODES, SPLIT_MODES, ExtractConfig
from cryssmex_jax._events import Events
from cryssmex_jax._extract import (
    STOP_REASONS,
    ExtractResult,
    ExtractState,
    IterationRecord,
    compiled_functions,
    extract,
)
from cryssmex_jax._extract import Context as ExtractContext
from cryssmex_jax._extract import init as extract_init
from cryssmex_jax._extract import step as extract_step
from cryssmex_jax._machine import Machine, Transitions
from cryssmex_jax._predict import *  # noqa: F403  (prediction / uncertainty API)

__all__ = [
    "Events",
    "ExtractConfig",
    "ExtractContext",
    "ExtractResult",
    "ExtractState",
    "IterationRecord",
    "MERGE_MODES",
    "Machine",
    "SPLIT_MODES",
    "STOP_REASONS",
    "Transitions",
    "compiled_functions",
    "extract",
    "extract_init",
    "extract_step",
    *_predict.__all__,
]
