"""RL²'s argument and env checks, and the env helpers its constructor uses."""

from __future__ import annotations

from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy, RecurrentMultiInputActorCriticPolicy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecMonitor

from sb3_meta.common.type_aliases import EnvSpec
from sb3_meta.common.validation import PPO_RULES, Check, check_integer, check_type
from sb3_meta.common.wrappers import trial_episodes_of
from sb3_meta.common.wrappers.trial import check_episodes_per_trial

#: the check of each argument of RL2's constructor (:mod:`sb3_meta.common.validation`); the trial arguments are
#: checked by :func:`check_trial_hyperparameters`
RL2_RULES: dict[str, Check] = {
    **PPO_RULES,
    "n_envs": check_integer,
    "eval_freq": partial(check_integer, minimum=0, none=True, hint=" (0 or None turns the evaluation off)"),
    "env_kwargs": partial(check_type, types=(dict, type(None)), what="a dict of keyword arguments, or None"),
}
EnvArg = EnvSpec | GymEnv | None


def is_env_factory(env: Any) -> bool:
    """Whether ``env`` is an env id or a callable making envs (RL2 then builds its trial envs from it)."""
    return isinstance(env, str) or (callable(env) and not isinstance(env, gym.Env | VecEnv))


def is_monitored(venv: VecEnv) -> bool:
    """Whether ``venv`` has a ``VecMonitor`` among its wrappers or a ``Monitor`` around every sub-env."""
    current = venv
    while isinstance(current, VecEnvWrapper):
        if isinstance(current, VecMonitor):
            return True
        current = current.venv
    try:
        return all(current.env_is_wrapped(Monitor))
    except (AttributeError, NotImplementedError):
        return False


def with_critic_memory(policy_kwargs: dict[str, Any] | None) -> dict[str, Any]:
    """``policy_kwargs`` with RL2's critic default: the critic reads the actor's LSTM (``shared_lstm=True``,
    ``enable_critic_lstm=False``) unless ``policy_kwargs`` sets either of the two."""
    kwargs = dict(policy_kwargs or {})
    if "shared_lstm" not in kwargs and "enable_critic_lstm" not in kwargs:
        kwargs.update(shared_lstm=True, enable_critic_lstm=False)
    return kwargs


def with_fused_adam(policy_kwargs: dict[str, Any]) -> dict[str, Any]:
    """``policy_kwargs`` with torch's fused Adam (the same update, one kernel for every parameter: 1.02x faster
    training of RL²'s experiment configuration on CPU) and SB3's ``eps=1e-5``, unless it sets
    ``optimizer_class`` or ``optimizer_kwargs``."""
    if "optimizer_class" in policy_kwargs or "optimizer_kwargs" in policy_kwargs:
        return policy_kwargs
    return {**policy_kwargs, "optimizer_kwargs": {"eps": 1e-5, "fused": True}}


def check_recurrent_policy(algorithm: str, policy_aliases: dict[str, Any], policy: Any) -> None:
    """``policy`` is one of ``policy_aliases`` or a ``RecurrentActorCriticPolicy`` subclass, else a ValueError."""
    fix = (
        f"{algorithm} needs a recurrent (LSTM) policy: use 'MlpLstmPolicy' for flat observations, "
        "'CnnLstmPolicy' for images or 'MultiInputLstmPolicy' for dict observations (a feed-forward policy adapted "
        "by gradient steps is MAML / EMAML's)"
    )
    if isinstance(policy, str):
        if policy not in policy_aliases:
            raise ValueError(f"{fix}; got {policy!r}")
    elif not (isinstance(policy, type) and issubclass(policy, RecurrentActorCriticPolicy)):
        raise ValueError(f"{fix}, or a subclass of sb3_contrib's RecurrentActorCriticPolicy; got {policy!r}")


def check_trial_hyperparameters(episodes_per_trial: Any, explore_episodes: Any) -> None:
    """``episodes_per_trial >= 1`` and ``0 <= explore_episodes < episodes_per_trial``, integers, else ValueError."""
    check_episodes_per_trial(episodes_per_trial)
    explore = explore_episodes
    if isinstance(explore, bool) or not isinstance(explore, int | np.integer) or explore < 0:
        raise ValueError(f"explore_episodes must be an integer >= 0 (paper: 3), got {explore!r}")
    if explore >= episodes_per_trial:
        raise ValueError(
            f"explore_episodes ({explore}) must be smaller than episodes_per_trial ({episodes_per_trial}) "
            "so that each trial has an exploit episode: lower explore_episodes to at most "
            f"{episodes_per_trial - 1}, or raise episodes_per_trial above {explore}"
        )


def check_trial_env(
    algorithm: str,
    venv: VecEnv,
    episodes_per_trial: int,
    observation_space: spaces.Space,
    policy_class: type,
    policy_kwargs: dict[str, Any],
) -> None:
    """``venv``'s sub-envs are trial envs of ``episodes_per_trial`` episodes whose observations suit
    ``policy_class`` (flat: an MLP policy, dict: a multi-input one), else a ValueError naming the fix."""
    episodes = trial_episodes_of(venv)
    if episodes is None:
        raise ValueError(
            f"{algorithm} needs trial envs: pass an env id or a callable (it then builds them), or "
            "wrap each sub-env in sb3_meta.TrialWrapper(env, episodes_per_trial=...)"
        )
    if episodes != episodes_per_trial:
        raise ValueError(
            f"The env's trials have {episodes} episodes but episodes_per_trial={episodes_per_trial}: "
            f"pass episodes_per_trial={episodes}, or wrap the envs with the episodes_per_trial you want"
        )
    is_dict = isinstance(observation_space, spaces.Dict)
    if is_dict != issubclass(policy_class, RecurrentMultiInputActorCriticPolicy):
        wanted = "'CnnLstmPolicy' or 'MultiInputLstmPolicy'" if is_dict else "'MlpLstmPolicy'"
        kind = "a dict (image or dict env)" if is_dict else "a flat vector"
        if "features_extractor_class" not in policy_kwargs:
            raise ValueError(f"The trial observations are {kind}: use {wanted}, not {policy_class.__name__}")
