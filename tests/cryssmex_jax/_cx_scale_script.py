"""Extract one ground-truth case at several magnitudes; print one JSON line per scale.

Run in a subprocess by test_scale.py, whose timeout is the bound on a hang."""

import json
import sys

import jax.numpy as jnp
import numpy as np
from _cx_util import make_case

import cryssmex_jax as cx
from cryssmex_jax._quantizer import quantize

_, events, _ = make_case(int(sys.argv[1]), 2, n_sequences=40, length=20)
base = None
for scale in (1.0, 1e-20, 1e19, 1e30, 2.0**70):
    ev = cx.Events(events.state * scale, events.input, events.output, events.next_state * scale)
    r = cx.extract(ev, cx.ExtractConfig())
    m = cx.Machine.from_json(r.machine.to_json())
    q = m.quantize(ev.state)
    row = {"scale": scale, "n_states": m.n_states, "k": m.scale_exponent}
    if base is None:
        base = (m, q)
    else:
        row["same_partition"] = bool(np.array_equal(q, base[1]))
        row["same_transitions"] = bool(
            all(
                np.array_equal(getattr(m.transitions, f), getattr(base[0].transitions, f))
                for f in ("q", "x", "y", "next_q", "count")
            )
        )
        row["exact_vectors"] = bool(
            all(
                np.array_equal(m.model_vectors(s), base[0].model_vectors(s) * scale)
                for s in range(m.n_states)
            )
        )
    print(json.dumps(row), flush=True)
# The kernel itself on vectors whose distances are inf (Machine.quantize refuses them): the
# descent still ends at a leaf.
far = jnp.asarray(np.array([[3e38, -3e38], [np.inf, 0.0]], np.float32))
print(json.dumps({"far": np.asarray(quantize(m.quantizer(), far, 2)).tolist()}), flush=True)
