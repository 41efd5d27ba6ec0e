"""sb3-contrib's LSTM policies with a fast path for training sequences.

sb3-contrib's ``RecurrentActorCriticPolicy._process_sequence`` steps the LSTM one time step at a time in
Python whenever any sequence of a minibatch starts an episode, which is nearly always. The rollout buffer
cuts its sequences at episode starts, so a training sequence starts an episode at most at its first step:
zeroing the initial state of the sequences that start one and running the whole minibatch through the LSTM
in one call computes the same function, many times faster. Sequences with an episode start further in
keep the per-step loop.
"""

from __future__ import annotations

from typing import cast

import torch as th
from sb3_contrib.common.recurrent.policies import (
    RecurrentActorCriticPolicy,
    RecurrentMultiInputActorCriticPolicy,
)
from torch import nn


def process_sequence(
    features: th.Tensor,
    lstm_states: tuple[th.Tensor, th.Tensor],
    episode_starts: th.Tensor,
    lstm: nn.LSTM,
) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
    """LSTM pass over padded sequences, as sb3-contrib's ``_process_sequence`` but in one call when possible.

    :param features: ``[n_seq * length, features_dim]``, sequence-major (as the buffer pads them)
    :param lstm_states: initial hidden and cell states, ``[n_layers, n_seq, hidden]`` each
    :param episode_starts: ``[n_seq * length]``, 1 where an episode starts (the state is reset there)
    :param lstm: the LSTM module
    :return: the LSTM output ``[n_seq * length, hidden]`` and the final states
    """
    n_seq = lstm_states[0].shape[1]
    starts = episode_starts.reshape((n_seq, -1)).swapaxes(0, 1)
    if starts.shape[0] > 1 and bool(th.any(starts[1:] != 0.0)):
        # An episode starts inside a sequence: only the per-step loop resets the state there.
        output, states = RecurrentActorCriticPolicy._process_sequence(features, lstm_states, episode_starts, lstm)
        return output, cast(tuple[th.Tensor, th.Tensor], states)
    keep = (1.0 - starts[0]).view(1, n_seq, 1)
    features_sequence = features.reshape((n_seq, -1, lstm.input_size)).swapaxes(0, 1)
    lstm_output, final_states = lstm(features_sequence, (keep * lstm_states[0], keep * lstm_states[1]))
    return th.flatten(lstm_output.transpose(0, 1), start_dim=0, end_dim=1), final_states


class MlpLstmPolicy(RecurrentActorCriticPolicy):
    """sb3-contrib's ``MlpLstmPolicy`` (same parameters, same outputs) with the one-call LSTM fast path."""

    _process_sequence = staticmethod(process_sequence)  # type: ignore[assignment]


class MultiInputLstmPolicy(RecurrentMultiInputActorCriticPolicy):
    """sb3-contrib's ``MultiInputLstmPolicy`` (dict observations) with the one-call LSTM fast path."""

    _process_sequence = staticmethod(process_sequence)  # type: ignore[assignment]


class CnnLstmPolicy(MultiInputLstmPolicy):
    """The policy for image envs in RL²: the trial input of an image env is a ``Dict`` (see ``TrialWrapper``).

    The image (key ``"observation"``) goes through SB3's ``NatureCNN``, the previous action, reward and
    boundary flag are flattened beside it (SB3's ``CombinedExtractor``), then the LSTM as usual. Same
    parameters as ``MultiInputLstmPolicy``.
    """
