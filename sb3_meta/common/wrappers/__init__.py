"""Wrappers that turn task-distribution envs into RL² trial envs, and E-RL²'s reward mask."""

from sb3_meta.common.wrappers.trial import TaskAtReset, TrialWrapper
from sb3_meta.common.wrappers.trial_inputs import TrialInputs
from sb3_meta.common.wrappers.vec_trial import (
    SubEnvTasks,
    VecExploreRewardMask,
    VecTrialWrapper,
    make_trial_vec_env,
    trial_episodes_of,
    without_reward_mask,
)

__all__ = [
    "SubEnvTasks",
    "TaskAtReset",
    "TrialInputs",
    "TrialWrapper",
    "VecExploreRewardMask",
    "VecTrialWrapper",
    "make_trial_vec_env",
    "trial_episodes_of",
    "without_reward_mask",
]
