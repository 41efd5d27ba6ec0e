"""A recurrent rollout buffer whose minibatches hold only real steps, laid out for a padding-free LSTM pass.

sb3-contrib's ``RecurrentRolloutBuffer`` cuts each minibatch into sequences (at episode starts and where the
sub-env changes) and pads all of them to the longest one: a minibatch of 2,048 real steps typically becomes
~50 sequences of ~120 steps, ~6,000 rows through the LSTM, the heads and the loss. ``PackedRecurrentRolloutBuffer``
draws exactly the same minibatches (same ``np.random`` call, same sequence cuts, same initial LSTM states) but
returns the real steps only, in the minibatch's order, plus a :class:`SequenceLayout` that tells the policy
how to run its LSTM over the sequences sorted by length, in time segments on the sequences still alive
(:func:`sb3_meta.rl2.policies.lstm_over_layout`).
"""

from __future__ import annotations

from collections.abc import Generator
from typing import Any, NamedTuple

import numpy as np
import torch as th
from sb3_contrib.common.recurrent.buffers import RecurrentRolloutBuffer
from sb3_contrib.common.recurrent.type_aliases import RNNStates
from stable_baselines3.common.buffers import RolloutBuffer

#: a new time segment starts when fewer than this fraction of its first step's sequences are still alive
#: (1.0: no padding at all, one LSTM call per distinct length; lower: fewer calls, a little padding)
SEGMENT_ALIVE_FRACTION = 0.6
_STATE_NAMES = ("hidden_states_pi", "cell_states_pi", "hidden_states_vf", "cell_states_vf")


class SequenceLayout(NamedTuple):
    """Where the real steps of a minibatch go in a padding-free LSTM pass.

    The sequences are sorted by length (longest first, ties in minibatch order). ``pad_index`` gathers the
    rows of the minibatch (plus one zero row, index ``n_rows``) into a time-major ``[max_length, n_seq]`` grid;
    ``segments`` are ``(t0, t1, alive)``: the LSTM runs time steps ``t0..t1-1`` on the first ``alive`` sorted
    sequences, carrying their state from the previous segment; ``out_index`` gives, for each row of the
    minibatch, its position in the concatenated segment outputs. Without segments (the compiled LSTM,
    :mod:`sb3_meta.rl2.native_lstm`): step ``t`` runs on the first ``step_alive[t]`` sorted sequences, and
    ``step_rows`` lists the minibatch row of each of their steps, step after step (no padding).
    """

    pad_index: th.Tensor
    n_seq: int
    segments: tuple[tuple[int, int, int], ...]
    out_index: th.Tensor
    step_alive: th.Tensor
    step_rows: th.Tensor


class PackedRolloutSamples(NamedTuple):
    """One minibatch of real steps, in the order of the buffer's (rotated) flat index; no padding, no mask."""

    observations: th.Tensor
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    lstm_states: RNNStates  # initial states of the sorted sequences, zeroed where a sequence starts an episode
    layout: SequenceLayout
    indices: np.ndarray  # flat buffer index (env-major, as sb3-contrib flattens) of each row


def sequence_layout(
    seq_starts: np.ndarray, n_rows: int, alive_fraction: float = SEGMENT_ALIVE_FRACTION
) -> tuple[SequenceLayout, np.ndarray]:
    """The layout of sequences starting at rows ``seq_starts`` (sorted, first 0) of an ``n_rows`` minibatch.

    :return: the layout and the sorted order of the sequences (``order[j]``: original index of sorted ``j``)
    """
    lengths = np.diff(np.append(seq_starts, n_rows))
    order = np.argsort(-lengths, kind="stable")
    sorted_lengths = lengths[order]
    n_seq, max_length = len(lengths), int(sorted_lengths[0])
    steps = np.arange(max_length)
    alive = np.searchsorted(-sorted_lengths, -steps, side="left")  # sequences with length > t
    segments = []
    t0 = 0
    while t0 < max_length:
        # alive is non-increasing: the segment ends at the first step with too few sequences alive
        t1 = t0 + 1 + int(np.searchsorted(-alive[t0 + 1 :], -alive_fraction * alive[t0], side="right"))
        segments.append((t0, t1, int(alive[t0])))
        t0 = t1
    grid = seq_starts[order][None, :] + steps[:, None]
    pad_index = np.where(steps[:, None] < sorted_lengths[None, :], grid, n_rows)
    # Row r belongs to sequence s (original order) at step k; its sorted rank j; its segment g.
    seq_of_row = np.repeat(np.arange(n_seq), lengths)
    step_of_row = np.arange(n_rows) - seq_starts[seq_of_row]
    rank = np.empty(n_seq, dtype=np.int64)
    rank[order] = np.arange(n_seq)
    starts = np.array([s[0] for s in segments])
    widths = np.array([s[2] for s in segments])
    offsets = np.concatenate(([0], np.cumsum(np.diff(np.append(starts, max_length)) * widths)[:-1]))
    segment_of_row = np.searchsorted(starts, step_of_row, side="right") - 1
    out_index = (
        offsets[segment_of_row] + (step_of_row - starts[segment_of_row]) * widths[segment_of_row] + rank[seq_of_row]
    )
    layout = SequenceLayout(
        th.as_tensor(pad_index.reshape(-1)),
        n_seq,
        tuple(segments),
        th.as_tensor(out_index, dtype=th.long),
        th.as_tensor(alive, dtype=th.long),
        th.as_tensor(pad_index[pad_index < n_rows], dtype=th.long),  # time-major, the alive prefix of each step
    )
    return layout, order


class PackedRecurrentRolloutBuffer(RecurrentRolloutBuffer):
    """sb3-contrib's ``RecurrentRolloutBuffer`` (same storage, same minibatches) yielding real steps only.

    :meth:`get` draws the same rotation of the flat index as sb3-contrib (one ``np.random.randint`` per call)
    and cuts the same sequences; each minibatch is a :class:`PackedRolloutSamples`. Steps where a sequence is
    cut at a minibatch or rollout boundary start from the LSTM state recorded during collection, as in
    sb3-contrib: the trial's memory is carried into the cut, only the gradient stops there.

    :param alive_fraction: segment rule of the layout (see :data:`SEGMENT_ALIVE_FRACTION`)
    Other parameters are ``RecurrentRolloutBuffer``'s.
    """

    alive_fraction: float = SEGMENT_ALIVE_FRACTION

    def reset(self) -> None:
        super().reset()
        self._flat: dict[str, th.Tensor] = {}

    def add(self, *args: Any, lstm_states: RNNStates, **kwargs: Any) -> None:  # type: ignore[override]
        """sb3-contrib's ``add``, storing the LSTM states with one copy each instead of two."""
        for name, state in zip(_STATE_NAMES, (*lstm_states.pi, *lstm_states.vf), strict=True):
            self.__dict__[name][self.pos] = state.cpu().numpy()
        RolloutBuffer.add(self, *args, **kwargs)

    def _prepare(self) -> None:
        # (n_steps, n_layers, n_envs, hidden) -> (n_steps, n_envs, n_layers, hidden), then env-major flat
        for name in ("hidden_states_pi", "cell_states_pi", "hidden_states_vf", "cell_states_vf"):
            self.__dict__[name] = self.__dict__[name].swapaxes(1, 2)
        names = ["observations", "actions", "values", "log_probs", "advantages", "returns", "episode_starts"]
        names += ["hidden_states_pi", "cell_states_pi", "hidden_states_vf", "cell_states_vf"]
        for name in names:
            self.__dict__[name] = self.swap_and_flatten(self.__dict__[name])
        self._flat = {name: self.to_torch(self.__dict__[name]) for name in names}
        self.generator_ready = True

    def get(self, batch_size: int | None = None) -> Generator[PackedRolloutSamples, None, None]:  # type: ignore[override]
        assert self.full, "Rollout buffer must be full before sampling from it"
        if not self.generator_ready:
            self._prepare()
        total = self.buffer_size * self.n_envs
        batch_size = total if batch_size is None else batch_size
        split_index = np.random.randint(total)  # noqa: NPY002  (the same draw as sb3-contrib's buffer)
        indices = np.concatenate((np.arange(split_index, total), np.arange(split_index)))
        # flat index i = env * n_steps + step: the sub-env changes where step == 0
        env_change = indices % self.buffer_size == 0
        starts = np.logical_or(self.episode_starts.reshape(-1)[indices] > 0, env_change)
        for start in range(0, total, batch_size):
            yield self._packed_samples(indices[start : start + batch_size], starts[start : start + batch_size])

    def _packed_samples(self, batch_inds: np.ndarray, seq_start: np.ndarray) -> PackedRolloutSamples:
        seq_start = seq_start.copy()
        seq_start[0] = True
        seq_starts = np.flatnonzero(seq_start)
        layout, order = sequence_layout(seq_starts, len(batch_inds), self.alive_fraction)
        flat = self._flat
        rows = th.as_tensor(batch_inds)
        first = th.as_tensor(batch_inds[seq_starts[order]])
        keep = (1.0 - flat["episode_starts"][first]).view(1, -1, 1)

        def initial(name: str) -> th.Tensor:
            # (n_seq, n_layers, hidden) -> (n_layers, n_seq, hidden), reset where the sequence starts an episode
            return (flat[name][first].swapaxes(0, 1) * keep).contiguous()

        return PackedRolloutSamples(
            observations=flat["observations"][rows],
            actions=flat["actions"][rows],
            old_values=flat["values"][rows].flatten(),
            old_log_prob=flat["log_probs"][rows].flatten(),
            advantages=flat["advantages"][rows].flatten(),
            returns=flat["returns"][rows].flatten(),
            lstm_states=RNNStates(
                (initial("hidden_states_pi"), initial("cell_states_pi")),
                (initial("hidden_states_vf"), initial("cell_states_vf")),
            ),
            layout=layout,
            indices=batch_inds,
        )
