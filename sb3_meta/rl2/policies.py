"""sb3-contrib's LSTM policies with fast paths for training and for collection.

- **One-call LSTM over padded sequences** (``process_sequence``, used wherever sb3-contrib's code calls
  ``_process_sequence``): the rollout buffer cuts its sequences at episode starts, so a training sequence
  starts an episode at most at its first step; zeroing the initial state of the sequences that start one and
  running the whole minibatch through the LSTM in one call computes the same function as sb3-contrib's
  per-step loop, many times faster. Sequences with an episode start further in keep the loop.
- **Padding-free training pass** (:meth:`FastRecurrentPolicyMixin.evaluate_actions_packed`, fed by
  :class:`~sb3_meta.rl2.buffers.PackedRecurrentRolloutBuffer`): features, heads and loss on the real steps
  only; the LSTM runs over the sequences sorted by length, in time segments on the sequences still alive.
- **Fused collection step** (:meth:`FastRecurrentPolicyMixin.collect_step`): one LSTM update per env step,
  the heads, and sampling with the same random draws as SB3's distribution objects, without building them.
"""

from __future__ import annotations

import math
from typing import Any, cast

import torch as th
from sb3_contrib.common.recurrent.policies import (
    RecurrentActorCriticPolicy,
    RecurrentMultiInputActorCriticPolicy,
)
from sb3_contrib.common.recurrent.type_aliases import RNNStates
from stable_baselines3.common.distributions import CategoricalDistribution, DiagGaussianDistribution
from torch import nn
from torch.nn import functional as F

from sb3_meta.common.functional import multinomial_one, plain_mlp_extractor
from sb3_meta.rl2 import native_lstm
from sb3_meta.rl2.buffers import SequenceLayout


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


def lstm_over_layout(
    features: th.Tensor, lstm_states: tuple[th.Tensor, th.Tensor], layout: SequenceLayout, lstm: nn.LSTM
) -> th.Tensor:
    """LSTM outputs of the real steps of a minibatch, in its row order, without running the padding.

    :param features: ``[n_rows, features_dim]``, the minibatch's rows
    :param lstm_states: initial states of the sorted sequences, ``[n_layers, n_seq, hidden]`` each
    :param layout: where the rows go (see :class:`~sb3_meta.rl2.buffers.SequenceLayout`)
    :param lstm: the LSTM module
    :return: ``[n_rows, hidden]``
    """
    if native_lstm.applies(lstm, features, lstm_states):
        return native_lstm.packed_lstm(lstm, features, lstm_states, layout.step_alive, layout.step_rows)
    padded = th.cat((features, features.new_zeros(1, features.shape[1])))[layout.pad_index]
    padded = padded.view(-1, layout.n_seq, features.shape[1])
    hidden, cell = lstm_states
    outputs = []
    for t0, t1, alive in layout.segments:
        output, (hidden, cell) = lstm(padded[t0:t1, :alive], (hidden[:, :alive], cell[:, :alive]))
        outputs.append(output.reshape(-1, output.shape[-1]))
    return th.cat(outputs)[layout.out_index]


_HALF_LOG_2PI = math.log(math.sqrt(2 * math.pi))


def lstm_step(
    lstm: nn.LSTM, features: th.Tensor, states: tuple[th.Tensor, th.Tensor]
) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
    """One time step of ``lstm`` (unidirectional, no projection) on ``features [batch, input]``: without
    autograd, through the compiled LSTM where it applies (:mod:`sb3_meta.rl2.native_lstm`: 0.5-0.6x the time
    of ``torch.lstm_cell`` at 64-256 envs, outputs within ~2e-7), else with ``torch.lstm_cell`` per layer
    (``nn.LSTM`` on one step costs 1.6x more on CPU, its oneDNN kernel's set-up, and rounds differently in
    the last bit of float32: the outputs agree to ~3e-8)."""
    if not th.is_grad_enabled() and native_lstm.applies(lstm, features, states):
        h, c = native_lstm.lstm_step(lstm, features, states)
        return h, (h.unsqueeze(0), c.unsqueeze(0))
    if lstm.num_layers == 1:  # the common case without the per-layer lists and stacks (same floats)
        weights = cast(list[th.Tensor], [lstm.weight_ih_l0, lstm.weight_hh_l0])
        biases = cast(list[th.Tensor | None], [lstm.bias_ih_l0, lstm.bias_hh_l0] if lstm.bias else [None, None])
        h, c = th.lstm_cell(features, (states[0][0], states[1][0]), *weights, *biases)
        return h, (h.unsqueeze(0), c.unsqueeze(0))
    hidden, cell = [], []
    output = features
    for layer in range(lstm.num_layers):
        weights = [getattr(lstm, f"{name}_l{layer}") for name in ("weight_ih", "weight_hh")]
        biases = [getattr(lstm, f"{name}_l{layer}") for name in ("bias_ih", "bias_hh")] if lstm.bias else [None, None]
        h, c = th.lstm_cell(output, (states[0][layer], states[1][layer]), *weights, *biases)
        hidden.append(h)
        cell.append(c)
        output = h
    return output, (th.stack(hidden), th.stack(cell))


def run_layers(module: nn.Module, x: th.Tensor) -> th.Tensor:
    """``module(x)`` for a ``Linear`` or a ``Sequential`` of layers, calling the functions their ``forward``
    calls (``F.linear``, ``F.relu``) without ``nn.Module.__call__``, less Python per step (other layers are
    called as modules). ``Tanh`` layers take :func:`~sb3_meta.rl2.native_lstm.tanh` (the compiled LSTM's
    tanh where it is built, within 5 float ulps of torch's; torch's exactly where it is not)."""
    layers = module if isinstance(module, nn.Sequential) else (module,)
    for layer in layers:
        kind = type(layer)
        if kind is nn.Linear:
            linear = cast(nn.Linear, layer)
            x = F.linear(x, linear.weight, linear.bias)
        elif kind is nn.Tanh:
            x = native_lstm.tanh(x)
        elif kind is nn.ReLU:
            x = F.relu(x, inplace=cast(nn.ReLU, layer).inplace)
        else:
            x = layer(x)
    return x


class FastRecurrentPolicyMixin:
    """The padding-free training pass and the fused collection step, for sb3-contrib's LSTM policies."""

    def evaluate_actions_packed(
        self, obs: Any, actions: th.Tensor, lstm_states: RNNStates, layout: SequenceLayout
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        """``evaluate_actions`` on the real steps of a packed minibatch (one row per step, no padding).

        :return: values ``[n_rows, 1]``, log-probabilities and entropies ``[n_rows]``
        """
        policy = cast(RecurrentActorCriticPolicy, self)
        pi_features, vf_features = self._features(obs)
        states_pi, states_vf = cast(tuple[th.Tensor, th.Tensor], lstm_states.pi), lstm_states.vf
        latent_pi = lstm_over_layout(pi_features, states_pi, layout, policy.lstm_actor)
        if policy.lstm_critic is not None:
            latent_vf = lstm_over_layout(
                vf_features, cast(tuple[th.Tensor, th.Tensor], states_vf), layout, policy.lstm_critic
            )
        elif policy.shared_lstm:
            latent_vf = latent_pi.detach()
        else:
            assert policy.critic is not None
            latent_vf = policy.critic(vf_features)
        extractor = policy.mlp_extractor
        if plain_mlp_extractor(extractor):
            latent_pi = run_layers(extractor.policy_net, latent_pi)  # what they call, with the compiled tanh
            latent_vf = run_layers(extractor.value_net, latent_vf)
        else:
            latent_pi, latent_vf = extractor.forward_actor(latent_pi), extractor.forward_critic(latent_vf)
        distribution = policy._get_action_dist_from_latent(latent_pi)
        values = run_layers(policy.value_net, latent_vf)
        return values, distribution.log_prob(actions), distribution.entropy()

    def _features(self, obs: Any) -> tuple[th.Tensor, th.Tensor]:
        features = cast(RecurrentActorCriticPolicy, self).extract_features(obs)
        return features if isinstance(features, tuple) else (features, features)

    def supports_packed_training(self) -> bool:
        """Whether :meth:`evaluate_actions_packed` computes what ``evaluate_actions`` does: true unless a
        subclass changed ``_process_sequence`` (which the packed pass does not call)."""
        return getattr(type(self), "_process_sequence", None) is process_sequence

    def supports_fused_collection(self) -> bool:
        """Whether :meth:`collect_step` applies: ``_process_sequence`` unchanged, categorical or
        diagonal-Gaussian actions (no gSDE, no squashing) and a plain unidirectional LSTM."""
        policy = cast(RecurrentActorCriticPolicy, self)
        plain = not policy.lstm_actor.bidirectional and not policy.lstm_actor.batch_first
        distribution = isinstance(policy.action_dist, CategoricalDistribution) or (
            isinstance(policy.action_dist, DiagGaussianDistribution) and not policy.squash_output
        )
        return self.supports_packed_training() and plain and distribution

    @th.no_grad()
    def collect_step(
        self, obs: Any, lstm_states: RNNStates, episode_starts: th.Tensor | None
    ) -> tuple[th.Tensor, th.Tensor, th.Tensor, RNNStates]:
        """``forward(obs, lstm_states, episode_starts)`` (sampled actions) for one env step, fused.

        One LSTM update per LSTM, the heads (:func:`run_layers`), and the sampling done as SB3's distribution
        objects do it (the same random draws: ``torch.multinomial``'s algorithm on the softmax of the normalised
        logits, or mean + std · standard normal), without building those objects. ``episode_starts=None`` means no
        sub-env starts an episode (the states are used as they are; the same floats as zeros). Only for
        :meth:`supports_fused_collection`.

        :return: actions (as ``forward`` shapes them), values ``[n_envs, 1]``, log-probabilities ``[n_envs]``
            and the new states
        """
        policy = cast(RecurrentActorCriticPolicy, self)
        pi_features, vf_features = self._features(obs)
        states_pi = cast(tuple[th.Tensor, th.Tensor], lstm_states.pi)
        states_vf = cast(tuple[th.Tensor, th.Tensor], lstm_states.vf)
        plan = self._step_plan(pi_features, states_pi)
        if plan is not None:  # the LSTM and both heads in one compiled call
            keep = None if episode_starts is None else 1.0 - episode_starts
            h, c, head, values = native_lstm.policy_step(plan, pi_features, states_pi, keep)
            actions, log_prob = self._draw(head)
            states = (h.unsqueeze(0), c.unsqueeze(0))  # the critic's are the actor's (as below)
            return actions, values, log_prob, RNNStates(states, states)
        if episode_starts is not None:
            keep = (1.0 - episode_starts).view(1, -1, 1)
            states_pi = (keep * states_pi[0], keep * states_pi[1])
            states_vf = (keep * states_vf[0], keep * states_vf[1])
        latent_pi, states_pi = lstm_step(policy.lstm_actor, pi_features, states_pi)
        if policy.lstm_critic is not None:
            latent_vf, states_vf = lstm_step(policy.lstm_critic, vf_features, states_vf)
        elif policy.shared_lstm:
            latent_vf = latent_pi
        else:
            assert policy.critic is not None
            latent_vf, states_vf = run_layers(policy.critic, vf_features), states_pi
        if policy.shared_lstm:
            states_vf = states_pi
        values = run_layers(policy.value_net, run_layers(policy.mlp_extractor.value_net, latent_vf))
        head = run_layers(policy.action_net, run_layers(policy.mlp_extractor.policy_net, latent_pi))
        actions, log_prob = self._draw(head)
        return actions, values, log_prob, RNNStates(states_pi, states_vf)

    def _step_plan(self, features: th.Tensor, states: tuple[th.Tensor, th.Tensor]) -> native_lstm.StepPlan | None:
        """The compiled step's plan where it applies: a critic that reads the actor's LSTM (``shared_lstm``) or,
        without an LSTM of its own, the shared features; SB3's ``MlpExtractor`` of ``Linear`` layers with
        ``Tanh`` or ``ReLU``; float32 on CPU; the compiled LSTM available. (The modules are read from
        ``_modules``: ``nn.Module.__getattr__`` costs a microsecond.)"""
        policy = cast(RecurrentActorCriticPolicy, self)
        if features.dtype != th.float32 or features.device.type != "cpu":
            return None
        shared = policy.shared_lstm
        if not shared and (policy.lstm_critic is not None or not policy.share_features_extractor):
            return None
        if states[0].dtype != th.float32 or states[0].device.type != "cpu":
            return None
        modules = cast(dict[str, nn.Module], policy._modules)
        extractor = modules["mlp_extractor"]
        if not plain_mlp_extractor(extractor):
            return None
        nets = cast(dict[str, nn.Module], extractor._modules)
        actor: tuple[nn.Module, ...] = (nets["policy_net"], modules["action_net"])
        critic: tuple[nn.Module, ...] = (nets["value_net"], modules["value_net"])
        if not shared:  # sb3-contrib's critic without memory: a linear layer on the features, then the same head
            critic = (modules["critic"], *critic)
        lstm = cast(nn.LSTM, modules["lstm_actor"])
        return native_lstm.step_plan(policy, lstm, actor, critic, critic_reads_input=not shared)

    @th.no_grad()
    def act_step(
        self,
        obs: Any,
        states_pi: tuple[th.Tensor, th.Tensor],
        episode_starts: th.Tensor | None,
        deterministic: bool = False,
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        """The actions of ``predict(obs, state, episode_start, deterministic)`` for one env step, fused as
        :meth:`collect_step` (the actor's LSTM and head only, the same random draws), on tensors: the caller
        keeps the actor's states between steps (``predict`` copies them to numpy and back at every step).
        Only for :meth:`supports_fused_collection`.

        :param states_pi: the actor LSTM's hidden and cell states, ``[n_layers, n_envs, hidden]`` each
        :return: actions (as ``predict`` shapes them, before clipping) and the new states
        """
        policy = cast(RecurrentActorCriticPolicy, self)
        pi_features = self._features(obs)[0]
        plan = self._step_plan(pi_features, states_pi)
        if plan is not None:  # the compiled step (its critic's output unused: a few % of the step)
            keep = None if episode_starts is None else 1.0 - episode_starts
            h, c, head, _ = native_lstm.policy_step(plan, pi_features, states_pi, keep)
            return self._draw(head, deterministic)[0], (h.unsqueeze(0), c.unsqueeze(0))
        if episode_starts is not None:
            keep = (1.0 - episode_starts).view(1, -1, 1)
            states_pi = (keep * states_pi[0], keep * states_pi[1])
        latent_pi, states_pi = lstm_step(policy.lstm_actor, pi_features, states_pi)
        head = run_layers(policy.action_net, run_layers(policy.mlp_extractor.policy_net, latent_pi))
        return self._draw(head, deterministic)[0], states_pi

    def _draw(self, head: th.Tensor, deterministic: bool = False) -> tuple[th.Tensor, th.Tensor]:
        """Actions from the action head's output as SB3's distribution objects draw them (``get_actions``),
        and their log-probabilities."""
        policy = cast(RecurrentActorCriticPolicy, self)
        if isinstance(policy.action_dist, CategoricalDistribution):
            # SB3's distribution normalises the logits by logsumexp and samples from their softmax: the same
            # values (to float rounding: log-probabilities within ~1e-7) at a quarter of the cost
            logits = th.log_softmax(head, dim=-1)
            probs = logits.exp()
            actions = probs.argmax(dim=-1, keepdim=True) if deterministic else multinomial_one(probs)
            log_prob = logits.gather(-1, actions).squeeze(-1)
            actions = actions.squeeze(-1)
        else:
            std = th.ones_like(head) * policy.log_std.exp()
            actions = head if deterministic else head + th.empty_like(head).normal_() * std
            log_prob = (-((actions - head) ** 2) / (2 * std**2) - std.log() - _HALF_LOG_2PI).sum(dim=1)
        return actions.reshape((-1, *policy.action_space.shape)), log_prob  # type: ignore[misc]


class MlpLstmPolicy(FastRecurrentPolicyMixin, RecurrentActorCriticPolicy):
    """sb3-contrib's ``MlpLstmPolicy`` (same parameters, same outputs) with the fast paths."""

    _process_sequence = staticmethod(process_sequence)  # type: ignore[assignment]


class MultiInputLstmPolicy(FastRecurrentPolicyMixin, RecurrentMultiInputActorCriticPolicy):
    """sb3-contrib's ``MultiInputLstmPolicy`` (dict observations) with the fast paths."""

    _process_sequence = staticmethod(process_sequence)  # type: ignore[assignment]


class CnnLstmPolicy(MultiInputLstmPolicy):
    """The policy for image envs in RL²: the trial input of an image env is a ``Dict`` (see ``TrialWrapper``).

    The image (key ``"observation"``) goes through SB3's ``NatureCNN``, the previous action, reward and
    boundary flag are flattened beside it (SB3's ``CombinedExtractor``), then the LSTM as usual. Same
    parameters as ``MultiInputLstmPolicy``.
    """
