"""A loaded machine is checked (every key, shape, index, value), and queries it cannot answer
(unseen input symbols, vectors too large for float32 distances, NaN) are refused in one line."""

import json
import warnings

import numpy as np
import pytest

import cryssmex_jax as cx


def _machine(**kw):
    """Root with two model vectors -> leaves q0 (near 0) and q1 (near 1); inputs 0 and 2 seen."""
    args = dict(
        kind=[1, 2, 2],
        mv_start=[0, 0, 0],
        mv_count=[2, 0, 0],
        vectors=[[0.0, 0.0], [1.0, 1.0]],
        child=[1, 2],
        transitions=cx.Transitions(
            q=[0, 0, 1], x=[0, 2, 0], y=[0, 1, 1], next_q=[1, 0, 0], count=[3, 1, 2]
        ),
        n_inputs=3,
        n_outputs=2,
        capacity=4,
    )
    args.update(kw)
    return cx.Machine(**args)


@pytest.fixture(scope="module")
def doc():
    return json.loads(_machine().to_json())


def _load(d):
    return cx.Machine.from_json(json.dumps(d))


def test_round_trip_keeps_bytes(doc):
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"))
    assert _load(doc).to_json() == text


@pytest.mark.parametrize("key", ["n_states", "vectors", "transitions", "chunk_size"])
def test_missing_key_is_named(doc, key):
    d = {k: v for k, v in doc.items() if k != key}
    with pytest.raises(cx.MachineError, match=f"missing key '{key}'"):
        _load(d)


def test_unknown_key_is_named(doc):
    with pytest.raises(cx.MachineError, match="unknown key 'colour'"):
        _load({**doc, "colour": 1})
    t = {**doc["transitions"], "p": [1]}
    with pytest.raises(cx.MachineError, match="'transitions' must have exactly the keys"):
        _load({**doc, "transitions": t})


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"child": [1, 1_000_000]}, r"child\[1\] = 1000000 is not a live node"),
        ({"child": [1, -7]}, r"child\[1\] = -7 is not a live node"),
        ({"child": [0, 2]}, "form a cycle"),
        ({"kind": [1, 2, 7]}, r"kind\[2\] = 7 is not a node kind"),
        ({"kind": [1, 2]}, r"mv_start must have shape \(2,\)"),
        ({"mv_count": [3, 0, 0]}, "node 0 has model vectors 0..2, outside 0..1"),
        ({"vectors": [[0.0, 0.0], [float("nan"), 1.0]]}, r"vectors\[1\]\[0\] = nan is not finite"),
        ({"vectors": [[0.0, 0.0], [1e30, 1.0]]}, "squared distances would overflow"),
        ({"vectors": [[0.0, 0.0]]}, r"vectors must have shape \(2, D >= 1\)"),
        ({"n_states": 3}, "'n_states' is 3, the quantizer has 2 live leaves"),
        ({"n_inputs": 2}, r"transitions.x\[1\] = 2 is out of range 0..1"),
        ({"capacity": 2}, "capacity 2 < number of nodes 3"),
        ({"capacity": 4.0}, "'capacity' must be an integer"),
        ({"kind": "abc"}, "'kind' must be a list"),
        ({"scale_exponent": 5000}, "scale_exponent 5000 is outside"),
        ({"normalizer": {"names": ["a"], "offset": [0.0], "scale": [1.0]}}, "'normalizer' has 1"),
    ],
)
def test_malformed_machine_is_refused_in_one_line(doc, change, match):
    with pytest.raises(cx.MachineError, match=match) as err:
        _load({**doc, **change})
    assert "\n" not in str(err.value)


def test_bad_transition_index_is_named(doc):
    t = {**doc["transitions"], "next_q": [1, 0, 5]}
    with pytest.raises(cx.MachineError, match=r"transitions.next_q\[2\] = 5 is out of range"):
        _load({**doc, "transitions": t})


def test_not_json_and_wrong_type_are_machine_errors():
    for text in ("", "{", "[1, 2]", "\x00\xff"):
        with pytest.raises(cx.MachineError):
            cx.Machine.from_json(text)


def test_unseen_input_symbols_are_refused_unless_asked():
    m = _machine()
    for x in (1, 3, 2**40):  # 1: inside 0..n_inputs-1 but never observed
        with pytest.raises(cx.InputError, match=rf"input symbol {x} at \[0, 1\] is never observed"):
            cx.predict(m, np.zeros(2), np.array([0, x]))
        with pytest.raises(cx.InputError, match=f"input symbol {x}"):
            cx.action_uncertainty(m, np.zeros(2), np.array([[x, -1]]))
    with pytest.raises(cx.InputError, match="input symbol -3"):
        cx.predict(m, np.zeros(2), np.array([[0, -3]]), unseen="no_mass")
    # The documented rule on request: an unseen symbol carries no mass, costing log|Y| a step.
    u = cx.action_uncertainty(m, np.zeros(2), np.array([0, 2**40]), unseen="no_mass")
    assert u.shape == (1,) and u[0] == pytest.approx(np.log(2))
    assert cx.predict(m, np.zeros(2), np.array([0, 1]), unseen="no_mass").mass[0, 1] == 0.0


def test_quantize_refuses_what_float32_cannot_compare():
    m = _machine()
    assert m.quantize(np.array([[0.1, 0.0], [0.9, 1.2]])).tolist() == [0, 1]
    assert m.quantize(np.array([[1e17, -1e17]]))[0] in (0, 1)  # far, but representable
    with pytest.raises(cx.InputError, match=r"row 1, component 0 is 1e\+30: beyond"):
        m.quantize(np.full((2, 2), 1e30) * np.array([[0], [1]]))
    with pytest.raises(cx.InputError, match=r"row 0, component 1 is nan: not finite"):
        m.quantize(np.array([[0.0, np.nan]]))
    with pytest.raises(cx.InputError, match="out of range"):
        m.model_vectors(2)
    with pytest.raises(
        cx.InputError, match=r"got float64 \(2,\) \(one vector: pass it as \[1, D\]"
    ):
        m.quantize(np.array([0.1, 0.0]))
    with pytest.raises(cx.InputError, match=r"got float64 \(1, 3\)$"):
        m.quantize(np.zeros((1, 3)))


def test_scaled_machine_quantizes_in_its_units():
    """A machine with scale_exponent k holds vectors x 2**k: queries are scaled the same way."""
    m = _machine(vectors=[[0.0, 0.0], [1.0, 1.0]], scale_exponent=-100)
    v = np.array([[0.1, 0.0], [0.9, 1.2]]) * 2.0**100
    assert m.quantize(v).tolist() == [0, 1]
    assert np.array_equal(m.model_vectors(1), np.array([[2.0**100, 2.0**100]]))
    assert '"scale_exponent":-100' in m.to_json()
    assert cx.Machine.from_json(m.to_json()).quantize(v).tolist() == [0, 1]
    assert '"scale_exponent":0' in _machine().to_json()


_NORM = {"names": ["p", "r"], "offset": [0.5, -1.0], "scale": [2.0, 0.25]}


def test_normalizer_and_scale_exponent_are_always_written(doc):
    assert doc["version"] == 2 and doc["normalizer"] is None and doc["scale_exponent"] == 0
    m = _load({**doc, "normalizer": _NORM})
    assert m.normalizer == cx.Normalizer.from_dict(_NORM) and not m.normalizer.is_identity
    assert json.loads(m.to_json())["normalizer"] == _NORM


@pytest.mark.parametrize("key", ["normalizer", "scale_exponent"])
def test_the_current_version_requires_normalizer_and_scale_exponent(doc, key):
    """A deleted normaliser must not read as the identity (raw vectors quantized as if
    normalised): the current version names the missing key."""
    d = {k: v for k, v in {**doc, "normalizer": _NORM}.items() if k != key}
    with pytest.raises(cx.MachineError, match=f"missing key '{key}'") as err:
        _load(d)
    assert "\n" not in str(err.value)


def test_a_version_1_machine_without_them_still_loads(doc):
    """Version 1 wrote the normaliser and the scale exponent only away from identity and 0."""
    old = {k: v for k, v in doc.items() if k not in ("normalizer", "scale_exponent")}
    m = _load({**old, "version": 1})
    assert m.normalizer.is_identity and m.scale_exponent == 0
    assert m.to_json() == _machine().to_json()  # written again in the current version
    m = _load({**old, "version": 1, "normalizer": _NORM, "scale_exponent": -3})
    assert m.normalizer == cx.Normalizer.from_dict(_NORM) and m.scale_exponent == -3
    for version in (0, 3, True, 2.0, "2"):
        with pytest.raises(cx.MachineError, match=f"unsupported version {version!r}"):
            _load({**doc, "version": version})


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"names": [1, "r"]}, r"'names'\[0\] = 1 is not a string"),
        ({"names": ["p", None]}, r"'names'\[1\] = None is not a string"),
        ({"names": "pr"}, "'names' must be a list, got str"),
        ({"colour": "red"}, "unknown key 'colour'"),
        ({"offset": [0.5, "a"]}, r"'offset'\[1\] = 'a' is not a number"),
        ({"scale": [True, 1.0]}, r"'scale'\[0\] = True is not a number"),
    ],
)
def test_malformed_normalizer_is_named(doc, change, match):
    with pytest.raises(cx.MachineError, match=match) as err:
        _load({**doc, "normalizer": {**_NORM, **change}})
    assert str(err.value).startswith("Machine.from_json: 'normalizer': ")
    assert "\n" not in str(err.value)


def test_a_vector_beyond_float32_is_named_as_written(doc):
    """1e39 overflows float32: the error names 1e+39 (not the inf of a cast), warning-free."""
    text = json.dumps({**doc, "vectors": [[0.0, 0.0], [1e39, 1.0]]})
    assert "1e+39" in text
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(cx.MachineError, match=r"vectors\[1\]\[0\] = 1e\+39 exceeds"):
            cx.Machine.from_json(text)
        with pytest.raises(cx.MachineError, match=r"vectors\[0\]\[1\] = -1e\+39 exceeds"):
            _machine(vectors=np.array([[0.0, -1e39], [1.0, 1.0]]))


def test_a_uint64_symbol_is_named_as_given():
    m = _machine()
    big = np.array([0, 2**63], np.uint64)  # cast to int64 it reads -2**63
    with pytest.raises(cx.InputError, match=rf"input symbol {2**63} at \[0, 1\] is never observed"):
        cx.predict(m, np.zeros(2), big)
    with pytest.raises(cx.InputError, match=f"input symbol {2**64 - 1} at"):
        cx.action_uncertainty(m, np.zeros(2), np.array([[2**64 - 1]], np.uint64))
    # With no_mass it is an unseen symbol like any other: no mass, log|Y| to the uncertainty.
    r = cx.predict(m, np.zeros(2), big, unseen="no_mass")
    assert r.mass.tolist() == [[1.0, 0.0]]
    u = cx.action_uncertainty(m, np.zeros(2), big, unseen="no_mass")
    assert u[0] == pytest.approx(np.log(2))
