"""RL²'s rollout collection: sb3-contrib's ``collect_rollouts`` with the policy's fused step per env step."""

from __future__ import annotations

from typing import TYPE_CHECKING, cast

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib.common.recurrent.buffers import RecurrentDictRolloutBuffer, RecurrentRolloutBuffer
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import VecEnv

from sb3_meta.rl2 import native_lstm
from sb3_meta.rl2.policies import FastRecurrentPolicyMixin

if TYPE_CHECKING:
    from sb3_meta.rl2.rl2 import RL2


def fused_collection_applies(model: RL2) -> bool:
    """Whether ``model`` collects with :func:`collect_rollouts_fused` (else sb3-contrib's collection): fast
    paths on, a policy whose :meth:`~sb3_meta.rl2.policies.FastRecurrentPolicyMixin.supports_fused_collection`
    and no gSDE. Any other recurrent SB3 model (stock ``RecurrentPPO``, without ``_fast_paths``): False."""
    policy = model.policy
    return (
        bool(getattr(model, "_fast_paths", False))
        and isinstance(policy, FastRecurrentPolicyMixin)
        and policy.supports_fused_collection()
        and not model.use_sde
    )


def collect_rollouts_fused(
    model: RL2, env: VecEnv, callback: BaseCallback, rollout_buffer: RolloutBuffer, n_rollout_steps: int
) -> bool:
    """sb3-contrib's ``collect_rollouts`` for ``model``, with its policy's fused step (where
    :func:`fused_collection_applies`).

    Same buffer contents, same random draws (tested): one LSTM update, the heads and the sampling per env
    step, no SB3 distribution objects, no copies of the LSTM states.
    """
    policy = cast(FastRecurrentPolicyMixin, model.policy)
    assert isinstance(rollout_buffer, RecurrentRolloutBuffer | RecurrentDictRolloutBuffer)
    assert model._last_obs is not None and model._last_lstm_states is not None
    policy.set_training_mode(False)
    native_lstm.forget_step_weights(policy)  # an update since the last rollout may have bypassed the version counters
    n_steps = 0
    rollout_buffer.reset()
    callback.on_rollout_start()
    lstm_states = model._last_lstm_states
    box = isinstance(model.action_space, spaces.Box)
    discrete = isinstance(model.action_space, spaces.Discrete)
    while n_steps < n_rollout_steps:
        obs_tensor = obs_as_tensor(model._last_obs, model.device)
        episode_starts = None  # no sub-env starts an episode: the LSTM states go in as they are
        if model._last_episode_starts.any():
            episode_starts = th.as_tensor(model._last_episode_starts, dtype=th.float32, device=model.device)
        actions, values, log_probs, lstm_states = policy.collect_step(obs_tensor, lstm_states, episode_starts)
        actions = actions.cpu().numpy()
        clipped_actions = actions
        if box:
            clipped_actions = np.clip(actions, model.action_space.low, model.action_space.high)
        new_obs, rewards, dones, infos = env.step(clipped_actions)
        model.num_timesteps += env.num_envs
        callback.update_locals(locals())
        if not callback.on_step():
            return False
        # SB3 reads "episode" and "is_success" only from the infos of sub-envs that are done: pass those only
        done_envs = np.flatnonzero(dones)
        model._update_info_buffer([infos[i] for i in done_envs], dones[done_envs])
        n_steps += 1
        if discrete:
            actions = actions.reshape(-1, 1)
        for idx in done_envs:
            # Bootstrap a time-limit truncation with the value function (never a trial end, see TrialWrapper)
            if infos[idx].get("terminal_observation") is not None and infos[idx].get("TimeLimit.truncated"):
                terminal_obs = policy.obs_to_tensor(infos[idx]["terminal_observation"])[0]
                with th.no_grad():
                    terminal_state = (
                        lstm_states.vf[0][:, idx : idx + 1, :].contiguous(),
                        lstm_states.vf[1][:, idx : idx + 1, :].contiguous(),
                    )
                    no_start = th.tensor([False], dtype=th.float32, device=model.device)
                    terminal_value = policy.predict_values(terminal_obs, terminal_state, no_start)[0]
                rewards[idx] += model.gamma * terminal_value
        rollout_buffer.add(
            model._last_obs,
            actions,
            rewards,
            model._last_episode_starts,
            values,
            log_probs,
            lstm_states=model._last_lstm_states,
        )
        model._last_obs = new_obs
        model._last_episode_starts = dones
        model._last_lstm_states = lstm_states
    with th.no_grad():
        episode_starts = th.as_tensor(dones, dtype=th.float32, device=model.device)
        values = policy.predict_values(obs_as_tensor(new_obs, model.device), lstm_states.vf, episode_starts)
    rollout_buffer.compute_returns_and_advantage(last_values=values, dones=dones)
    callback.on_rollout_end()
    return True
