"""Exact power-of-two rescaling of state vectors into the range float32 distances can represent.

The quantizer compares squared distances ``Σ (v - m)²`` in float32. Vectors of magnitude ~1e19
overflow them (every distance inf: no nearest model vector), vectors of ~1e-20 underflow them
(every distance 0: no split ever separates two vectors). Multiplying by ``2**k`` rounds no
normal float and changes no comparison, so the extractor works on ``v · 2**k`` with ``k`` chosen
from the data (:func:`exponent_for`, applied by :func:`rescale`) and the machine stores ``k``: ``Machine.quantize`` applies
the same factor, ``model_vectors`` undoes it. Data whose largest magnitude lies inside
``2**±WINDOW`` keeps ``k = 0``: the very same float32 arrays as without rescaling.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["WINDOW", "component_limit", "exponent_for", "rescale"]

# Largest magnitudes in [2**-WINDOW, 2**WINDOW) are used as given. Inside it a squared
# difference at float32 resolution (2**-24 of the magnitude) stays a normal float32 (>= 2**-126)
# and the sum of D squares of differences stays finite for any practical D.
WINDOW = 32


def exponent_for(max_abs: float) -> int:
    """``k`` for data of largest magnitude ``max_abs``: 0 inside the window, else the ``k`` that
    puts the largest magnitude in [0.5, 1)."""
    m = float(max_abs)
    if m == 0.0 or not math.isfinite(m):
        return 0
    _, e = math.frexp(m)  # m = f · 2**e, f in [0.5, 1)
    if -WINDOW < e <= WINDOW:
        return 0
    return -e


def component_limit(dim: int) -> float:
    """Largest magnitude of a component (in the quantizer's space) whose squared distance to a
    model vector of the same bound is finite in float32: ``D · (2 · limit)² <= 2**126``."""
    return 2.0**62 / math.sqrt(max(int(dim), 1))


def rescale(v, k: int) -> np.ndarray:
    """float32 ``v · 2**k`` (``k = 0``: ``v`` as float32, bit for bit)."""
    if k == 0:
        return np.asarray(v, np.float32)
    return (np.asarray(v, np.float64) * 2.0**k).astype(np.float32)
