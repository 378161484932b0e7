"""A recurrent next-label predictor: the LSTM (or GRU) peer of CrySSMEx.

A yardstick, not the product: a small recurrent network that reads a push step by step and
predicts the distribution of the next output label, in every evaluation mode of the automaton
(one-step / filtered, forecast from a step t0, outcome from the initial state), with ONE network.
The scenario's own follow-up work predicted polyflap pushes with LSTMs (Roa et al., "Offline and
active gradient-based learning strategies in a pushing scenario", 2010).

Steps (one push, T its padded step count; outputs y_1..y_T as in ``experiments.evaluate``): the
step t = 0..T-1 reads the input vector

    u_t = [motor features m (M), t / T_max, onehot(y_t) (Y; zeros at t = 0),
           o_t * s_t (D), o_t]                                               # [M + 1 + Y + D + 1]

with o_t = 1 when step t is observed (t <= observed_until), and returns
``p(y_{t+1} | u_0..u_t) = softmax(W h_t + b)`` with h_t the cell's output. Where the label y_t is not
observed (t > observed_until) its one-hot is replaced by the network's own predicted distribution
of y_t from step t-1, and the state s_t by zeros (o_t = 0 says so). Hence ``observed_until = T``
is the teacher-forced one-step / filtered prediction, ``observed_until = t0`` a forecast from step
t0 feeding its own predictions, and ``observed_until = 0`` the open-loop outcome prediction from the
initial state s_0.

Training ("observation dropout"): each time a push enters a batch it gets a fresh cut
t0 ~ Uniform{0..T_i} (or, with probability ``RecurrentConfig.teacher_forcing``, t0 = T_i: the whole
push observed; default 0, see the config); before the cut the inputs are the true states and labels (teacher forcing),
from the cut on exactly the inference computation above (hidden states, own predictions fed back),
and the loss is the cross-entropy of the true label at every recorded step. This is the simplest
scheme that makes forecasting work: the network is trained on the very computation it runs in every
mode, so there is no train/test mismatch to schedule away (scheduled sampling's mixing probability
and its schedule are two hyperparameters we do not need). The fed-back distribution is under
``stop_gradient``: it is the model's prediction, an input of the next step, not a free code the loss
could shape (and the gradient stays a sum of per-step terms, which trains stably with clipping).

Why flax (``nnx``): a kept, maintained JAX network library from Google with tested LSTM and
GRU cells (``nnx.OptimizedLSTMCell``, ``nnx.GRUCell``) and the functional ``split`` / ``merge`` API,
so the parameters are a plain pytree that ``jax.jit``, ``jax.vmap``, ``lax.scan`` and optax handle;
flax 0.12 installs beside jax 0.10.2 without changing jax, jaxlib or orbax. Optax trains it (adam
with global-norm clipping), the optimiser the project already uses.

Compiled once per shape: the pushes are padded (empty pushes, empty steps) to ``bucket``ed
counts, so every fit and prediction of about the same size -- the folds of one run -- reuses one
program for the epoch, the validation loss and the prediction; a batch of padding only leaves
the parameters alone.

Determinism: the validation split is a NumPy permutation of the seed, the initial parameters,
batch order and cuts come from ``jax.random.key(seed)``; on the CPU the same data and config give
bit-identical parameters and predictions (tested). Computation is float32 (flax's default
parameter dtype); predictions are returned as float64 rows that sum to 1.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

try:
    from flax import nnx
except ImportError as e:  # an optional extra: say which
    raise ImportError(
        "experiments.peers.network needs flax (the 'peers' extra): pip install -e '.[peers]' in the checkout"
    ) from e

# The config lives with the other configs (flax-free, so [compare] loads without the extra).
from experiments.config import RecurrentConfig

__all__ = [
    "FitReport",
    "PushSequences",
    "RecurrentConfig",
    "RecurrentModel",
    "fit_recurrent",
]


# ----------------------------------------------------------------------------------------- data


@dataclasses.dataclass(frozen=True, eq=False)
class PushSequences:
    """Pushes as padded NumPy arrays (B pushes, T = padded step count).

    ===========  ==================  ==========================================================
    states       float [B, T+1, D]   state vector s_t per frame, already normalised by the caller
    motor        float [B, M]        motor features of the push's action (normalised likewise)
    outputs      int [B, T]          label code of y_{t+1} in 0..n_outputs-1; -1 at t >= length
    lengths      int [B]             recorded steps T_i (0..T)
    n_outputs    int                 number of labels Y
    ===========  ==================  ==========================================================

    ``outputs[:, t]`` is the label of the step from s_t to s_{t+1}. Frames and labels after a
    push's length are never read for its loss and its predicted rows there are 0.
    """

    states: np.ndarray
    motor: np.ndarray
    outputs: np.ndarray
    lengths: np.ndarray
    n_outputs: int

    def __post_init__(self):
        c = "PushSequences"
        for name, kind, ndim in (
            ("states", "f", 3),
            ("motor", "f", 2),
            ("outputs", "i", 2),
            ("lengths", "i", 1),
        ):
            a = getattr(self, name)
            if not isinstance(a, np.ndarray):
                raise ValueError(f"{c}.{name}: expected a numpy array, got {type(a).__name__}")
            if a.dtype.kind != kind or a.ndim != ndim:
                want = {"f": "float", "i": "int"}[kind]
                raise ValueError(
                    f"{c}.{name}: expected {want} with {ndim} axes, got {a.dtype} {a.shape}"
                )
        if not isinstance(self.n_outputs, int) or isinstance(self.n_outputs, bool):
            raise ValueError(f"{c}.n_outputs: expected an int, got {self.n_outputs!r}")
        if self.n_outputs < 1:
            raise ValueError(f"{c}.n_outputs={self.n_outputs}; must be >= 1")
        b, t = self.outputs.shape
        if self.states.shape[:2] != (b, t + 1):
            raise ValueError(
                f"{c}.states: shape {self.states.shape} does not start with (B, T+1) = "
                f"({b}, {t + 1}) from outputs {self.outputs.shape}"
            )
        if self.motor.shape[0] != b:
            raise ValueError(f"{c}.motor: {self.motor.shape[0]} rows, outputs has B={b}")
        if self.lengths.shape != (b,):
            raise ValueError(f"{c}.lengths: shape {self.lengths.shape}, expected ({b},)")
        if b and (self.lengths.min() < 0 or self.lengths.max() > t):
            raise ValueError(f"{c}.lengths: values must lie in 0..T={t}")
        valid = np.arange(t)[None, :] < self.lengths[:, None]  # [B, T]
        y = self.outputs
        if np.any(valid & ((y < 0) | (y >= self.n_outputs))):
            raise ValueError(
                f"{c}.outputs: recorded labels must lie in 0..n_outputs-1={self.n_outputs - 1}"
            )
        if np.any(~valid & (y != -1)):
            raise ValueError(f"{c}.outputs: steps at or after lengths must be -1 (padding)")
        frame_ok = np.arange(t + 1)[None, :] <= self.lengths[:, None]  # [B, T+1]
        if not np.all(np.isfinite(self.states[frame_ok])):
            raise ValueError(f"{c}.states: non-finite values in recorded frames")
        if not np.all(np.isfinite(self.motor)):
            raise ValueError(f"{c}.motor: non-finite values")

    def __len__(self) -> int:
        return int(self.outputs.shape[0])

    @property
    def n_steps(self) -> int:
        """T, the padded step count."""
        return int(self.outputs.shape[1])

    def take(self, index) -> PushSequences:
        """The pushes ``index`` (int array), same padding."""
        i = np.asarray(index, dtype=np.int64)
        return PushSequences(
            self.states[i], self.motor[i], self.outputs[i], self.lengths[i], self.n_outputs
        )


def bucket(n: int) -> int:
    """``n`` rounded up to the next of 8 steps per power of two (1..8, 10, 12, .., 16, 20, ..):
    the padded sizes the compiled programs see, so folds of nearly the same size share one
    program and the padding wastes at most an eighth."""
    if n <= 8:
        return max(n, 1)
    step = 1 << (int(n - 1).bit_length() - 4)
    return -(-n // step) * step


def _device_data(seqs: PushSequences, rows: int | None = None) -> dict[str, jax.Array]:
    """The arrays the compiled functions read (float32 / int32), padded to ``rows`` pushes
    (default: ``bucket(B)``) and ``bucket(T)`` steps with empty pushes and steps (length 0,
    label -1: no loss, no prediction read)."""
    b, t = seqs.outputs.shape
    rows = bucket(b) if rows is None else rows
    steps = bucket(t)
    states = np.zeros((rows, steps + 1, seqs.states.shape[2]), np.float32)
    states[:b, : t + 1] = seqs.states
    motor = np.zeros((rows, seqs.motor.shape[1]), np.float32)
    motor[:b] = seqs.motor
    outputs = np.full((rows, steps), -1, np.int32)
    outputs[:b, :t] = seqs.outputs
    lengths = np.zeros(rows, np.int32)
    lengths[:b] = seqs.lengths
    return {
        "states": jnp.asarray(states),  # [B, T+1, D]
        "motor": jnp.asarray(motor),  # [B, M]
        "outputs": jnp.asarray(outputs),  # [B, T]
        "lengths": jnp.asarray(lengths),  # [B]
    }


# --------------------------------------------------------------------------------------- config


# -------------------------------------------------------------------------------------- network


class _Net(nnx.Module):
    """Recurrent cell + linear head to the label logits."""

    def __init__(self, n_in: int, hidden: int, n_out: int, cell: str, rngs: nnx.Rngs):
        # OptimizedLSTMCell: the same LSTM equations as nnx.LSTMCell with the four gates in one
        # matmul per input (two matmuls per step instead of eight).
        make = nnx.OptimizedLSTMCell if cell == "lstm" else nnx.GRUCell
        self.cell = make(n_in, hidden, rngs=rngs)
        self.head = nnx.Linear(hidden, n_out, rngs=rngs)


def _zero_carry(cell: nnx.Module) -> Any:
    """Zero initial carry of one push: (c, h) for the LSTM, h for the GRU."""
    h = jnp.zeros((cell.hidden_features,), jnp.float32)
    return h if isinstance(cell, nnx.GRUCell) else (h, h)


def _logits_one(
    graphdef: nnx.GraphDef,
    params: nnx.State,
    states: jax.Array,  # [T+1, D]
    motor: jax.Array,  # [M]
    outputs: jax.Array,  # [T]
    observed_until: jax.Array,  # [] int32
    t_max: jax.Array,  # [] float32
) -> jax.Array:
    """Logits of p(y_{t+1} | u_0..u_t) for t = 0..T-1 of one push (module docstring): [T, Y]."""
    net = nnx.merge(graphdef, params)
    n_steps = outputs.shape[0]
    n_out = net.head.out_features
    # onehot(y_t) for t = 0..T-1: zeros at t = 0, then outputs[t-1] (-1 padding -> zeros).
    prev_true = jnp.concatenate(
        [jnp.zeros((1, n_out), jnp.float32), jax.nn.one_hot(outputs[:-1], n_out, dtype=jnp.float32)]
    )  # [T, Y]
    carry0 = _zero_carry(net.cell)

    def step(carry, xs):
        cell_carry, prev_pred = carry
        t, s_t, y_prev = xs
        obs = t <= observed_until
        prev = jnp.where(obs, y_prev, prev_pred)  # [Y]; at t = 0 both are zeros
        o = obs.astype(jnp.float32)
        u = jnp.concatenate([motor, (t.astype(jnp.float32) / t_max)[None], prev, s_t * o, o[None]])
        cell_carry, h = net.cell(cell_carry, u)
        logits = net.head(h)  # [Y]
        return (cell_carry, jax.lax.stop_gradient(jax.nn.softmax(logits))), logits

    xs = (jnp.arange(n_steps, dtype=jnp.int32), states[:-1], prev_true)
    _, logits = jax.lax.scan(step, (carry0, jnp.zeros((n_out,), jnp.float32)), xs)
    return logits  # [T, Y]


def _batch_logits(graphdef, params, data, observed_until, t_max) -> jax.Array:
    """[B, T, Y] logits: `_logits_one` vmapped over the pushes (the one batch axis)."""
    return jax.vmap(_logits_one, in_axes=(None, None, 0, 0, 0, 0, None))(
        graphdef, params, data["states"], data["motor"], data["outputs"], observed_until, t_max
    )


def _step_nll(graphdef, params, data, observed_until, t_max) -> tuple[jax.Array, jax.Array]:
    """Per-step negative log-likelihood [B, T] of the true label, and the recorded-step mask."""
    logits = _batch_logits(graphdef, params, data, observed_until, t_max)
    n_steps = data["outputs"].shape[1]
    mask = jnp.arange(n_steps, dtype=jnp.int32)[None, :] < data["lengths"][:, None]  # [B, T]
    labels = jnp.where(mask, data["outputs"], 0)
    nll = optax.softmax_cross_entropy_with_integer_labels(logits, labels)  # [B, T]
    return nll, mask.astype(jnp.float32)


def _optimizer(learning_rate, max_grad_norm) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), optax.adam(learning_rate))


def _take(data: dict[str, jax.Array], index: jax.Array) -> dict[str, jax.Array]:
    return {k: v[index] for k, v in data.items()}


def _epoch(
    graphdef, batch_size, params, opt_state, key, data, n_real, t_max, learning_rate, clip, tf
):
    """One pass over the training pushes in shuffled batches (module docstring, "Training").

    ``data`` holds ``n_real`` pushes (a traced count) and then empty padding pushes up to a
    multiple of ``batch_size``: the real ones are shuffled into the first batches, and a batch
    with no real push leaves the parameters and the optimiser alone.
    Returns (params, opt_state, mean training loss per recorded step over the epoch).
    """
    n = data["outputs"].shape[0]
    n_batches = n // batch_size
    k_perm, k_cut = jax.random.split(key)
    real = jnp.arange(n) < n_real
    order = jnp.where(real, jax.random.uniform(k_perm, (n,)), 2.0)
    index = jnp.argsort(order).reshape(n_batches, batch_size)  # real pushes first, shuffled
    weight = (jnp.arange(n) < n_real).astype(jnp.float32)
    weight = weight.reshape(n_batches, batch_size)  # padded rows weigh 0
    cut_keys = jax.random.split(k_cut, n_batches)
    tx = _optimizer(learning_rate, clip)

    def loss_fn(p, batch, cut, w):
        nll, mask = _step_nll(graphdef, p, batch, cut, t_max)
        m = mask * w[:, None]
        return jnp.sum(nll * m) / jnp.maximum(jnp.sum(m), 1.0), jnp.sum(m)

    def body(carry, xs):
        p, s, tot, cnt = carry
        idx, w, k = xs
        batch = _take(data, idx)
        k_full, k_t0 = jax.random.split(k)
        full = jax.random.bernoulli(k_full, tf, (batch_size,))
        t0 = jax.random.randint(k_t0, (batch_size,), 0, batch["lengths"] + 1)  # 0..T_i
        cut = jnp.where(full, batch["lengths"], t0)
        (loss, n_obs), grads = jax.value_and_grad(loss_fn, has_aux=True)(p, batch, cut, w)

        def update(p, s):
            # optax's adam computes its bias correction as ``b ** count`` (Python float ** int32),
            # which jax_numpy_dtype_promotion="strict" (our tests) refuses; optax's own code, so
            # the standard promotion is switched on for this one call only.
            with jax.numpy_dtype_promotion("standard"):
                updates, s = tx.update(grads, s, p)
            return optax.apply_updates(p, updates), s

        p, s = jax.lax.cond(jnp.sum(w) > 0, update, lambda p, s: (p, s), p, s)
        return (p, s, tot + loss * n_obs, cnt + n_obs), None

    zero = jnp.zeros((), jnp.float32)
    (params, opt_state, tot, cnt), _ = jax.lax.scan(
        body, (params, opt_state, zero, zero), (index, weight, cut_keys)
    )
    return params, opt_state, tot / jnp.maximum(cnt, 1.0)


def _mean_nll(graphdef, params, data, observed_until, t_max) -> jax.Array:
    """Mean negative log-likelihood per recorded step (the validation loss)."""
    nll, mask = _step_nll(graphdef, params, data, observed_until, t_max)
    return jnp.sum(nll * mask) / jnp.maximum(jnp.sum(mask), 1.0)


# The compiled units (jitted once here, at the entry points' level; the helpers above are pure).
# graphdef and batch_size are static: a second fit or prediction of the same shapes reuses the
# compiled program.
_epoch_jit = jax.jit(_epoch, static_argnums=(0, 1))
_mean_nll_jit = jax.jit(_mean_nll, static_argnums=(0,))
_probs_jit = jax.jit(
    lambda g, p, d, ou, tm: jax.nn.softmax(_batch_logits(g, p, d, ou, tm), axis=-1),
    static_argnums=(0,),
)


# ---------------------------------------------------------------------------------------- model


@dataclasses.dataclass(frozen=True, eq=False)
class RecurrentModel:
    """A fitted recurrent next-label predictor.

    graphdef / params: the flax ``nnx.split`` of the network (static structure, float32 arrays);
    t_max: the T that scales the time input t / T_max (the training data's padded step count).
    """

    config: RecurrentConfig
    graphdef: nnx.GraphDef
    params: nnx.State
    n_outputs: int
    state_dim: int
    motor_dim: int
    t_max: int

    @property
    def n_parameters(self) -> int:
        """Number of trainable scalars (cell + head)."""
        return int(sum(int(np.prod(a.shape)) for a in jax.tree_util.tree_leaves(self.params)))

    def _check(self, seqs: PushSequences) -> None:
        if not isinstance(seqs, PushSequences):
            raise ValueError(f"seqs: expected PushSequences, got {type(seqs).__name__}")
        for name, got, want in (
            ("states", seqs.states.shape[2], self.state_dim),
            ("motor", seqs.motor.shape[1], self.motor_dim),
            ("n_outputs", seqs.n_outputs, self.n_outputs),
        ):
            if got != want:
                raise ValueError(f"PushSequences.{name}: width {got}, the model was fit on {want}")

    def output_probs(self, seqs: PushSequences, observed_until) -> np.ndarray:
        """float64 [B, T, Y]: row t = p(y_{t+1} | inputs up to step t), steps t > observed_until
        hidden (their states zeroed, their labels replaced by the model's own predictions).

        observed_until: int [B] (or one int for all pushes) in 0..T. ``T``: one-step / filtered
        (teacher forced on the observed states and labels); ``t0``: forecast from step t0;
        ``0``: open-loop outcome prediction from the initial state. Rows t >= lengths are 0.
        """
        self._check(seqs)
        b, t = seqs.outputs.shape
        ou = np.broadcast_to(np.asarray(observed_until), (b,))
        if ou.dtype.kind not in "iu":
            raise ValueError(f"observed_until: expected ints, got {ou.dtype}")
        if b and (ou.min() < 0 or ou.max() > t):
            raise ValueError(f"observed_until: values must lie in 0..T={t}")
        if b == 0 or t == 0:
            return np.zeros((b, t, self.n_outputs), np.float64)
        data = _device_data(seqs)
        ou_rows = np.zeros(data["lengths"].shape[0], np.int32)
        ou_rows[:b] = ou
        p = _probs_jit(
            self.graphdef,
            self.params,
            data,
            jnp.asarray(ou_rows),
            jnp.asarray(self.t_max, jnp.float32),
        )
        p = np.asarray(p, dtype=np.float64)[:b, :t]
        p /= p.sum(axis=-1, keepdims=True)
        p[np.arange(t)[None, :] >= seqs.lengths[:, None]] = 0.0
        return p


@dataclasses.dataclass(frozen=True, eq=False)
class FitReport:
    """What `fit_recurrent` did.

    seconds: wall time of the fit (host timer, compilation included);
    epochs: epochs run; best_epoch: the 0-based epoch whose parameters were kept;
    train_loss / validation_loss: per epoch, mean NLL per recorded step (nats) -- training
    under the epoch's random cuts, validation under the fixed cuts below;
    stopped_early: patience ran out before max_epochs;
    validation_index: int [n_val], the held-out pushes (indices into the training sequences);
    validation_observed_until: int [n_val], their fixed cuts (drawn once from the seed);
    n_train, n_validation, n_parameters.
    """

    seconds: float
    epochs: int
    best_epoch: int
    train_loss: tuple[float, ...]
    validation_loss: tuple[float, ...]
    stopped_early: bool
    validation_index: np.ndarray
    validation_observed_until: np.ndarray
    n_train: int
    n_validation: int
    n_parameters: int


def _split(n: int, cfg: RecurrentConfig) -> tuple[np.ndarray, np.ndarray]:
    """Seeded (fit, validation) push indices, sorted; at least one push in each."""
    if n < 2:
        raise ValueError(f"fit_recurrent: need at least 2 training pushes, got {n}")
    n_val = min(max(round(cfg.validation_fraction * n), 1), n - 1)
    perm = np.random.default_rng(cfg.seed).permutation(n)
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


_DEFAULT_CONFIG = RecurrentConfig()  # frozen: one shared default is safe


def fit_recurrent(
    train: PushSequences, cfg: RecurrentConfig = _DEFAULT_CONFIG
) -> tuple[RecurrentModel, FitReport]:
    """Fit the recurrent predictor on ``train`` with early stopping (module docstring).

    A seeded ``cfg.validation_fraction`` of the pushes is held out; each epoch trains on the rest
    (`_epoch`, one compiled program) and scores the held-out pushes under fixed seeded cuts
    (observed_until ~ Uniform{0..T_i}, drawn once, so the score is comparable across epochs and
    covers every mode). The parameters of the epoch with the lowest validation loss are returned;
    training stops after ``cfg.patience`` epochs without a lower one.
    """
    if not isinstance(train, PushSequences):
        raise ValueError(f"train: expected PushSequences, got {type(train).__name__}")
    if not isinstance(cfg, RecurrentConfig):
        raise ValueError(f"cfg: expected RecurrentConfig, got {type(cfg).__name__}")
    if train.n_steps < 1:
        raise ValueError("PushSequences.outputs: need T >= 1 steps to fit")
    t_start = time.perf_counter()
    fit_idx, val_idx = _split(len(train), cfg)
    batch_size = min(cfg.batch_size, len(fit_idx))
    fit_rows = batch_size * bucket(-(-len(fit_idx) // batch_size))
    fit_data = _device_data(train.take(fit_idx), fit_rows)
    val_data = _device_data(train.take(val_idx))
    n_real = jnp.asarray(len(fit_idx), jnp.int32)
    val_lengths = train.lengths[val_idx]
    rng = np.random.default_rng([cfg.seed, 1])
    val_t0 = rng.integers(0, val_lengths + 1)  # [n_val]
    val_full = rng.random(len(val_idx)) < cfg.teacher_forcing
    val_cut = np.where(val_full, val_lengths, val_t0)  # the training cuts' law, drawn once
    val_cut_j = np.zeros(val_data["lengths"].shape[0], np.int32)
    val_cut_j[: len(val_cut)] = val_cut
    val_cut_j = jnp.asarray(val_cut_j)

    d, m, y = train.states.shape[2], train.motor.shape[1], train.n_outputs
    key_init, key_train = jax.random.split(jax.random.key(cfg.seed))
    net = _Net(m + 1 + y + d + 1, cfg.hidden, y, cfg.cell, nnx.Rngs(params=key_init))
    graphdef, params = nnx.split(net, nnx.Param)
    rest = nnx.state(net, nnx.Not(nnx.Param))
    if jax.tree_util.tree_leaves(rest):  # the network holds nothing but parameters
        raise AssertionError(f"unexpected non-parameter state in the network: {rest}")
    lr = jnp.asarray(cfg.learning_rate, jnp.float32)
    clip = jnp.asarray(cfg.max_grad_norm, jnp.float32)
    tf = jnp.asarray(cfg.teacher_forcing, jnp.float32)
    opt_state = _optimizer(lr, clip).init(params)
    t_max = jnp.asarray(train.n_steps, jnp.float32)

    best, best_epoch, best_params, stopped = math.inf, -1, params, False
    train_hist: list[float] = []
    val_hist: list[float] = []
    for epoch in range(cfg.max_epochs):
        key_train, key_epoch = jax.random.split(key_train)
        params, opt_state, loss = _epoch_jit(
            graphdef,
            batch_size,
            params,
            opt_state,
            key_epoch,
            fit_data,
            n_real,
            t_max,
            lr,
            clip,
            tf,
        )
        val = float(_mean_nll_jit(graphdef, params, val_data, val_cut_j, t_max))
        train_hist.append(float(loss))
        val_hist.append(val)
        if val < best:
            best, best_epoch, best_params = val, epoch, params
        elif epoch - best_epoch >= cfg.patience:
            stopped = True
            break
    if not math.isfinite(best):
        raise FloatingPointError(
            f"fit_recurrent: validation loss never finite (last {val_hist[-1]}); "
            f"lower RecurrentConfig.learning_rate={cfg.learning_rate}"
        )
    model = RecurrentModel(
        config=cfg,
        graphdef=graphdef,
        params=best_params,
        n_outputs=y,
        state_dim=d,
        motor_dim=m,
        t_max=train.n_steps,
    )
    report = FitReport(
        seconds=time.perf_counter() - t_start,
        epochs=len(val_hist),
        best_epoch=best_epoch,
        train_loss=tuple(train_hist),
        validation_loss=tuple(val_hist),
        stopped_early=stopped,
        validation_index=val_idx,
        validation_observed_until=val_cut,
        n_train=len(fit_idx),
        n_validation=len(val_idx),
        n_parameters=model.n_parameters,
    )
    return model, report
