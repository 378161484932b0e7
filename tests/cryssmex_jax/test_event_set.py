"""Bad input raises ValueError naming the problem, and Events pools sequences (docs/cryssmex.md §1)."""

import numpy as np
import pytest

import cryssmex_jax as cx


def _seq(t=3, d=2, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(t + 1, d)), rng.integers(0, 3, t), rng.integers(0, 2, t)


def test_from_sequences_pools_events_in_order():
    (s0, x0, y0), (s1, x1, y1) = _seq(3), _seq(2, seed=1)
    ev = cx.Events.from_sequences([s0, s1], [x0, x1], [y0, y1])
    assert ev.n_events == 5 and ev.dim == 2
    np.testing.assert_array_equal(ev.state, np.concatenate([s0[:-1], s1[:-1]]).astype(np.float32))
    np.testing.assert_array_equal(
        ev.next_state, np.concatenate([s0[1:], s1[1:]]).astype(np.float32)
    )
    np.testing.assert_array_equal(ev.input, np.concatenate([x0, x1]))
    assert ev.fingerprint == cx.Events.from_sequences([s0, s1], [x0, x1], [y0, y1]).fingerprint
    assert ev.fingerprint != cx.Events.from_sequences([s1, s0], [x1, x0], [y1, y0]).fingerprint


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda s, x, y: (s.at_nan(), x, y), "NaN or inf"),
        (lambda s, x, y: (s.at_inf(), x, y), "NaN or inf"),
        (
            lambda s, x, y: (s, [xi[:-1] for xi in x], y),
            "sequence 0: 4 states, 2 inputs, 3 outputs",
        ),
        (lambda s, x, y: (s, x, [yi[:-1] for yi in y]), "sequence 0"),
        (lambda s, x, y: (s, [xi - 5 for xi in x], y), "non-negative"),
        (lambda s, x, y: (s, x, [yi + 0.5 for yi in y]), "non-integer"),
        (lambda s, x, y: ([s[0], s[1][:, :1]], x, y), "sequence 1: state dimension D=1 differs"),
        (lambda s, x, y: (s[:1], x, y), "counts must match"),
        (lambda s, x, y: ([], [], []), "empty"),
        (lambda s, x, y: ([[[0.0, 1.0], [1.0]], *s[1:]], x, y), "sequence 0"),
    ],
)
def test_bad_sequences_raise_value_error(mutate, message):
    class S(list):
        def at_nan(self):
            out = [a.copy() for a in self]
            out[1][2, 0] = np.nan
            return out

        def at_inf(self):
            out = [a.copy() for a in self]
            out[0][0, 1] = np.inf
            return out

    (s0, x0, y0), (s1, x1, y1) = _seq(3), _seq(3, seed=1)
    s, x, y = mutate(S([s0, s1]), [x0, x1], [y0, y1])
    with pytest.raises(ValueError, match=message):
        cx.Events.from_sequences(s, x, y)


def test_nan_error_names_the_sequence():
    (s0, x0, y0), (s1, x1, y1) = _seq(3), _seq(3, seed=1)
    s1 = s1.copy()
    s1[2, 0] = np.nan
    with pytest.raises(ValueError, match=r"sequence 1: states\[1\]: state vectors contain NaN"):
        cx.Events.from_sequences([s0, s1], [x0, x1], [y0, y1])


def test_bad_flat_events_raise_value_error():
    s = np.zeros((4, 2))
    x = np.zeros(4, int)
    with pytest.raises(ValueError, match="empty"):
        cx.Events(np.zeros((0, 2)), np.zeros(0, int), np.zeros(0, int), np.zeros((0, 2)))
    with pytest.raises(ValueError, match=r"Events.input: length 3 differs"):
        cx.Events(s, x[:3], x, s)
    with pytest.raises(ValueError, match=r"Events.next_state: dimension D=3 differs"):
        cx.Events(s, x, x, np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"Events.output: symbols must be non-negative"):
        cx.Events(s, x, x - 1, s)
    with pytest.raises(ValueError, match=r"Events.input: symbols must be non-negative integers"):
        cx.Events(s, x + 0.25, x, s)
    bad = s.copy()
    bad[3, 1] = np.inf
    with pytest.raises(
        ValueError, match=r"Events.next_state: state vectors contain NaN or inf \(first at row 3\)"
    ):
        cx.Events(s, x, x, bad)


def test_extract_and_config_validation():
    with pytest.raises(ValueError, match=r"ExtractConfig.split='best'"):
        cx.ExtractConfig(split="best")
    with pytest.raises(ValueError, match=r"ExtractConfig.merge"):
        cx.ExtractConfig(merge="exact")
    with pytest.raises(ValueError, match=r"ExtractConfig.patience=0: must be an integer >= 1"):
        cx.ExtractConfig(patience=0)
    with pytest.raises(ValueError, match=r"ExtractConfig.min_split_events=0: must be an integer"):
        cx.ExtractConfig(min_split_events=0)
    with pytest.raises(ValueError, match=r"ExtractConfig.next_state_fallback='yes'"):
        cx.ExtractConfig(next_state_fallback="yes")
    cfg = cx.ExtractConfig(merge="support", min_split_events=1, next_state_fallback=False)
    assert cx.ExtractConfig(**cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="initial_capacity=12"):
        cx.ExtractConfig(initial_capacity=12)
    with pytest.raises(ValueError, match=r"must be a cryssmex_jax.Events"):
        cx.extract({"state": []})
