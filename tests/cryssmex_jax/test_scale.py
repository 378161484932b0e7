"""Extraction and quantization at any magnitude of the state vectors: the same machine (up to the
units of its vectors) at x1e-20, x1e19, x1e30 as at x1; the subprocess timeout bounds a hang."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cryssmex_jax as cx

HERE = Path(__file__).parent


@pytest.mark.slow
def test_extraction_is_scale_invariant_and_every_descent_returns():
    proc = subprocess.run(
        [sys.executable, str(HERE / "_cx_scale_script.py"), "3"],
        cwd=HERE,
        capture_output=True,
        text=True,
        timeout=600,  # a hang (the candidate loop on inf distances) fails here
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    *rows, far = [json.loads(line) for line in proc.stdout.splitlines()]
    assert all(0 <= q < rows[0]["n_states"] for q in far["far"])  # inf distances: still a leaf
    assert [r["scale"] for r in rows] == [1.0, 1e-20, 1e19, 1e30, 2.0**70]
    base = rows[0]
    assert base["n_states"] >= 3 and base["k"] == 0  # ordinary data: not rescaled
    for r in rows[1:]:
        assert r["k"] != 0
        assert r["n_states"] == base["n_states"], r
        assert r["same_partition"] and r["same_transitions"], r
    # A power of two is an exact change of units: the very same vectors in those units.
    assert rows[-1]["exact_vectors"]


def test_unrepresentable_vectors_are_refused_naming_row_component_and_value():
    s = np.ones((5, 3))
    s[3, 2] = 1e39  # finite in float64, inf in float32
    with pytest.raises(ValueError, match=r"row 3, component 2 is 1e\+39"):
        cx.Events(s, np.zeros(5, np.int64), np.zeros(5, np.int64), np.ones((5, 3)))
    states = [np.ones((4, 3)), np.ones((3, 3))]
    states[1][1, 0] = np.nan
    with pytest.raises(ValueError, match=r"sequence 1: .*first at row 1\); component 0 is nan"):
        cx.Events.from_sequences(states, [np.zeros(3, int), np.zeros(2, int)], [[0] * 3, [0] * 2])


def test_exponent_keeps_ordinary_data_unscaled():
    from cryssmex_jax._scale import exponent_for, rescale

    assert [exponent_for(m) for m in (0.0, 1.0, 3.5, 1e-9, 1e9)] == [0] * 5
    assert exponent_for(1e19) == -64 and exponent_for(1e-20) == 66
    v = np.array([1.5, -2.25e19, 7e-3], np.float32)
    assert rescale(v, 0).dtype == np.float32 and np.array_equal(rescale(v, 0), v)
    assert np.array_equal(rescale(v, -64).astype(np.float64) * 2.0**64, v.astype(np.float64))
