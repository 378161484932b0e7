"""Ground-truth machines for the cryssmex_jax tests: random minimal Mealy machines embedded in R^d."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class GroundTruth:
    delta: np.ndarray  # int [Q, X] next state
    lam: np.ndarray  # int [Q, X] output
    centers: np.ndarray  # float [Q, d] cluster centres
    noise: float  # per-coordinate standard deviation of the embedding noise

    @property
    def n_states(self) -> int:
        return int(self.delta.shape[0])


def n_minimal_states(delta: np.ndarray, lam: np.ndarray) -> int:
    """Number of states of the minimal Mealy machine equivalent to (delta, lam) (Moore refinement)."""
    n_q = delta.shape[0]
    _, block = np.unique(lam, axis=0, return_inverse=True)
    block = block.reshape(-1)
    while True:
        sig = np.concatenate([lam, block[delta]], axis=1)
        _, new = np.unique(sig, axis=0, return_inverse=True)
        new = new.reshape(-1)
        if len(np.unique(new)) == len(np.unique(block)):
            return len(np.unique(new))
        block = new
    return n_q


def _reachable(delta: np.ndarray) -> bool:
    seen, todo = {0}, [0]
    while todo:
        q = todo.pop()
        for nq in delta[q]:
            if int(nq) not in seen:
                seen.add(int(nq))
                todo.append(int(nq))
    return len(seen) == delta.shape[0]


def random_mealy(rng, n_states: int, n_inputs: int, n_outputs: int):
    """A random minimal, connected Mealy machine (rejection sampling)."""
    for _ in range(10_000):
        delta = rng.integers(0, n_states, size=(n_states, n_inputs))
        lam = rng.integers(0, n_outputs, size=(n_states, n_inputs))
        if _reachable(delta) and n_minimal_states(delta, lam) == n_states:
            return delta, lam
    raise RuntimeError("no minimal machine found")


def random_centers(rng, n_states: int, dim: int, min_dist: float) -> np.ndarray:
    """Cluster centres in [0, 1]^d with pairwise distance >= min_dist (rejection sampling)."""
    for _ in range(10_000):
        c = rng.uniform(0.0, 1.0, size=(n_states, dim))
        d = np.linalg.norm(c[:, None] - c[None, :], axis=-1) + np.eye(n_states) * 1e9
        if d.min() >= min_dist:
            return c
    raise RuntimeError("could not place centres")


def ground_truth(seed: int, n_states: int, n_inputs: int, n_outputs: int, dim: int) -> GroundTruth:
    rng = np.random.default_rng(seed)
    delta, lam = random_mealy(rng, n_states, n_inputs, n_outputs)
    min_dist = 0.08 if dim == 2 else 0.3
    centers = random_centers(rng, n_states, dim, min_dist)
    # Noise well inside the cell: its norm is ~ noise * sqrt(d) << min_dist / 2.
    noise = min_dist / (12.0 * np.sqrt(dim))
    return GroundTruth(delta, lam, centers, float(noise))


def sample(gt: GroundTruth, rng, n_sequences: int, length: int):
    """Sequences (states [T+1, d], inputs [T], outputs [T]) from random start states."""
    states, inputs, outputs, hidden = [], [], [], []
    n_q, n_x = gt.delta.shape
    d = gt.centers.shape[1]
    for _ in range(n_sequences):
        q = int(rng.integers(n_q))
        xs = rng.integers(0, n_x, size=length)
        qs = [q]
        ys = []
        for x in xs:
            ys.append(int(gt.lam[q, x]))
            q = int(gt.delta[q, x])
            qs.append(q)
        qs = np.asarray(qs)
        vec = gt.centers[qs] + rng.normal(0.0, gt.noise, size=(length + 1, d))
        states.append(vec.astype(np.float32))
        inputs.append(xs.astype(np.int64))
        outputs.append(np.asarray(ys, np.int64))
        hidden.append(qs)
    return states, inputs, outputs, hidden


def stochastic_sequences(
    rng, n_sequences: int, length: int, p: float = 0.5, dim: int = 2, noise: float = 0.0
):
    """A 4-state automaton, 1 input; from state 0 the output is 1 w.p. ``p`` (then state 1) else 0
    (then state 2); 1 -> 3 (output 0), 2 -> 3 (output 1), 3 -> 0 (output 0). With ``noise=0`` every
    visit of a state has the same vector, so the branch cannot be split away."""
    centers = np.array([[0, 0], [1, 0], [0, 1], [1, 1]], np.float32)[:, :dim]
    states, inputs, outputs = [], [], []
    for _ in range(n_sequences):
        q = int(rng.integers(4))
        qs, ys = [q], []
        for _ in range(length):
            if q == 0:
                if rng.random() < p:
                    y, q = 1, 1
                else:
                    y, q = 0, 2
            elif q == 1:
                y, q = 0, 3
            elif q == 2:
                y, q = 1, 3
            else:
                y, q = 0, 0
            ys.append(y)
            qs.append(q)
        vec = centers[np.asarray(qs)] + rng.normal(0.0, noise, size=(length + 1, centers.shape[1]))
        states.append(vec.astype(np.float32))
        inputs.append(np.zeros(length, np.int64))
        outputs.append(np.asarray(ys, np.int64))
    return states, inputs, outputs


def make_case(seed: int, dim: int, n_sequences: int = 80, length: int = 25):
    """Ground-truth case ``seed``: (truth, events, rng for fresh data). Sizes drawn at
    random: 3-30 states, 2-6 inputs, 2-5 outputs."""
    import cryssmex_jax as cx

    rng = np.random.default_rng(seed)
    n_q = int(rng.integers(3, 31))
    n_x = int(rng.integers(2, 7))
    n_y = int(rng.integers(2, 6))
    gt = ground_truth(seed, n_q, n_x, n_y, dim)
    states, inputs, outputs, _ = sample(gt, rng, n_sequences, length)
    return gt, cx.Events.from_sequences(states, inputs, outputs), rng


def assert_matches_reference(events, cfg, result):
    """The compiled result equals the vectorised NumPy reference (tests/reference/cryssmex_np.py):
    states, counts, history (noise counts included), stop reason, model vectors."""
    from reference import cryssmex_np as ref

    quant, a, reason, history = ref.extract_with(
        cfg, events.state, events.input, events.output, events.next_state
    )
    assert result.stop_reason == reason
    got = [(h.iteration, h.n_states, h.n_nondeterministic, h.n_noise) for h in result.history]
    assert got == [(h[0], h[1], h[4], h[5]) for h in history]
    assert result.iterations == len(history) - 1
    np.testing.assert_allclose(
        [(h.sum_n_HY, h.sum_n_HQ) for h in result.history],
        [(h[2], h[3]) for h in history],
        rtol=1e-4,
        atol=1e-3,
    )
    m = result.machine
    t = m.transitions
    got_t = np.stack([t.q, t.x, t.y, t.next_q, t.count], 1).astype(np.int64)
    np.testing.assert_array_equal(got_t, np.concatenate([a["rows"], a["count"][:, None]], 1))
    assert m.n_states == a["n_states"]
    np.testing.assert_array_equal(m.quantize(events.state), a["q"])
    np.testing.assert_array_equal(m.quantize(events.next_state), a["next_q"])
    # The reference's walks, each continued from its previous leaf, end where one from the root does.
    np.testing.assert_array_equal(quant.quantize(events.state.astype(np.float64)), a["q"])
    np.testing.assert_array_equal(quant.quantize(events.next_state.astype(np.float64)), a["next_q"])
    # Same model vectors (float32 sums vs float64 reference).
    leaves = quant.live()
    for q in range(m.n_states):
        want = quant.vectors[quant.child == leaves[q]]
        np.testing.assert_allclose(m.model_vectors(q), want, rtol=1e-4, atol=1e-5)


def assert_recovers(gt: GroundTruth, result, rng, n_fresh: int = 20, length: int = 15):
    """Deterministic, minimal, isomorphic to the truth on every observed transition, and the true
    outputs on fresh sequences wherever the data covered the transitions."""
    import cryssmex_jax as cx

    m = result.machine
    noise = result.history[-1].n_noise
    # With the default noise rule a clean case may end with a few events left as
    # noise (a vector of a cut cluster in a neighbour's cell): then the machine is
    # deterministic up to them and every (state, input)'s majority transition is the true one.
    assert result.converged and result.stop_reason == "deterministic"
    assert m.is_deterministic or 0 < noise <= 0.005 * int(m.transitions.count.sum())
    assert m.n_states == n_minimal_states(gt.delta, gt.lam) == gt.n_states
    # The cluster centres map one-to-one onto the states ...
    state_of = m.quantize(gt.centers.astype(np.float32))
    assert sorted(state_of.tolist()) == list(range(m.n_states))
    true_of = np.argsort(state_of)
    # ... and every observed transition (every majority one, with noise) is the true one.
    t = m.transitions
    o = np.lexsort((-t.count, t.x, t.q))
    keep = np.ones(len(o), bool)
    keep[1:] = (t.q[o][1:] != t.q[o][:-1]) | (t.x[o][1:] != t.x[o][:-1])
    sel = o if noise == 0 else o[keep]
    np.testing.assert_array_equal(gt.lam[true_of[t.q[sel]], t.x[sel]], t.y[sel])
    np.testing.assert_array_equal(gt.delta[true_of[t.q[sel]], t.x[sel]], true_of[t.next_q[sel]])
    states, inputs, outputs, _ = sample(gt, rng, n_fresh, length)
    covered = 0
    for s, xs, ys in zip(states, inputs, outputs, strict=True):
        pred = cx.predict(m, s[0], xs, pose=False).output_probs[0]  # [T, n_outputs]
        mass = pred.sum(axis=1) > 0
        # Mass is lost only at an unobserved transition, and then for good.
        assert np.all(np.diff(mass.astype(int)) <= 0)
        np.testing.assert_allclose(pred[mass].sum(axis=1), 1.0)
        np.testing.assert_array_equal(pred[mass].argmax(axis=1), ys[mass])
        if noise == 0:
            np.testing.assert_array_equal(pred[mass].max(axis=1), 1.0)
        covered += int(mass.sum())
    assert covered >= 0.5 * n_fresh * length


def kill_case():
    """Events + config shared by the SIGKILL test and its subprocess (several iterations)."""
    import cryssmex_jax as cx

    _, events, _ = make_case(2, 2)
    return events, cx.ExtractConfig(split="weakest")


def make_noisy_case(seed: int, dim: int, kind: str, n_sequences: int = 120, length: int = 25):
    """Ground-truth case ``seed`` with stray vectors, as :func:`make_case`.

    ``kind="stray"``: three vectors of the sampled sequences are moved into another state's
    cell (drawn around that state's centre), so each sits among the wrong cluster both as the
    state of one event and the next state of the previous one. ``kind="label"``: 0.1 % of the
    outputs (at least two) are replaced by another output symbol.
    """
    import cryssmex_jax as cx

    rng = np.random.default_rng(seed)
    n_q = int(rng.integers(3, 31))
    n_x = int(rng.integers(2, 7))
    n_y = int(rng.integers(2, 6))
    gt = ground_truth(seed, n_q, n_x, n_y, dim)
    states, inputs, outputs, hidden = sample(gt, rng, n_sequences, length)
    if kind == "stray":
        for _ in range(3):
            i = int(rng.integers(n_sequences))
            t = int(rng.integers(1, length))  # inside the sequence: state and next state
            other = (int(hidden[i][t]) + 1 + int(rng.integers(n_q - 1))) % n_q
            states[i][t] = gt.centers[other] + rng.normal(0.0, gt.noise, size=dim)
    elif kind == "label":
        n_flip = max(2, round(1e-3 * n_sequences * length))
        for _ in range(n_flip):
            i, t = int(rng.integers(n_sequences)), int(rng.integers(length))
            outputs[i][t] = (outputs[i][t] + 1 + int(rng.integers(n_y - 1))) % n_y
    else:
        raise ValueError(f"make_noisy_case: kind={kind!r}; allowed 'stray', 'label'")
    return gt, cx.Events.from_sequences(states, inputs, outputs), rng


def assert_recovers_noisy(gt: GroundTruth, result, rng, n_fresh: int = 100, length: int = 20):
    """Stray events left as noise: the run ends on "deterministic" (no candidate left), the true
    state count, centres one-to-one onto states, and >= 99.9 % of the fresh steps with mass
    predicted right (the machine's most likely output), mass on at least half of them."""
    import cryssmex_jax as cx

    m = result.machine
    assert result.converged and result.stop_reason == "deterministic", result.stop_reason
    assert m.n_states == gt.n_states, (m.n_states, gt.n_states)
    state_of = m.quantize(gt.centers.astype(np.float32))
    assert sorted(state_of.tolist()) == list(range(m.n_states))
    states, inputs, outputs, _ = sample(gt, rng, n_fresh, length)
    right = covered = 0
    for s, xs, ys in zip(states, inputs, outputs, strict=True):
        pred = cx.predict(m, s[0], xs, pose=False).output_probs[0]  # [T, n_outputs]
        mass = pred.sum(axis=1) > 0
        right += int((pred[mass].argmax(axis=1) == ys[mass]).sum())
        covered += int(mass.sum())
    assert covered >= 0.5 * n_fresh * length
    assert right >= 0.999 * covered, (right, covered)


def rest_pose_case(seed: int, n_sequences: int = 60, length: int = 12):
    """Ground truth (4 states, 3 inputs, 3 outputs, d = 2) whose sequences all start from ONE
    resting vector (0.2, 0.2) + 1e-6 (π, e), as every push starts from the same pose: the first
    step, input 3, has a random output 0/1 there. The pair observed only at the rest vector has
    groups of identical vectors with different outputs: their means must tie exactly (where
    otherwise compiled and reference part on the paper's events). Returns the events."""
    import cryssmex_jax as cx

    rng = np.random.default_rng(seed)
    gt = ground_truth(seed, 4, 3, 3, 2)
    states, inputs, outputs, _ = sample(gt, rng, n_sequences, length)
    rest = np.float32([0.2, 0.2]) + np.float32(1e-6) * np.float32([np.pi, np.e])
    for i in range(n_sequences):
        states[i] = np.concatenate([rest[None], states[i]]).astype(np.float32)
        inputs[i] = np.concatenate([[3], inputs[i]])
        outputs[i] = np.concatenate([[rng.integers(2)], outputs[i]])
    return cx.Events.from_sequences(states, inputs, outputs)


def run_steps(events, cfg, pad: bool = True):
    """(stop reason, final ExtractState, Machine) of init + step with a context padded or not."""
    import cryssmex_jax as cx

    ctx, st = cx.init(events, cfg, pad=pad)
    reason = None
    while reason is None:
        st, reason = cx.step(ctx, st)
    return reason, st, ctx.machine(st)
