"""cryssmex_jax: CrySSMEx (Jacobsson 2006) compiled with JAX.

``Events`` (the event set), ``ExtractConfig``, ``extract`` (the loop), the extracted
``Machine`` (quantizer + sparse ``Transitions``), the one forward pass ``forward`` over
``Transitions`` (open loop, filtered on outputs / observed states, one step, forecast), and
prediction / action uncertainty built on it.

Compiled programs are kept on disk between processes by default (JAX's persistent cache and the
package's serialized executables, under ``$XDG_CACHE_HOME/polyflap-automata/jax``): a second
process skips compilation. ``POLYFLAP_JAX_CACHE=off`` (``CACHE_ENV``) turns both off,
``POLYFLAP_JAX_CACHE=DIR`` moves them; ``enable_compilation_cache(DIR)`` chooses in code. Errors are ``ValueError`` subclasses with one-line
messages: ``MachineError`` (a malformed machine or machine file), ``InputError`` (a query the
machine cannot answer: an unseen input symbol, a vector float32 distances cannot represent).
"""

from cryssmex_jax._cache import ENV as CACHE_ENV
from cryssmex_jax._cache import enable_compilation_cache
from cryssmex_jax._config import MERGE_MODES, SPLIT_MODES, ExtractConfig
from cryssmex_jax._errors import InputError, MachineError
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
from cryssmex_jax._forward import Transitions, forward
from cryssmex_jax._machine import Machine
from cryssmex_jax._normalize import NORMALIZE_MODES, Normalizer
from cryssmex_jax._predict import (
    Prediction,
    action_uncertainty,
    action_uncertainty_batch,
    predict,
    predict_batch,
    state_centroids,
)

__all__ = [
    "CACHE_ENV",
    "MERGE_MODES",
    "NORMALIZE_MODES",
    "SPLIT_MODES",
    "STOP_REASONS",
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
    "Prediction",
    "Transitions",
    "action_uncertainty",
    "action_uncertainty_batch",
    "compiled_functions",
    "enable_compilation_cache",
    "extract",
    "extract_init",
    "extract_step",
    "forward",
    "predict",
    "predict_batch",
    "state_centroids",
]
