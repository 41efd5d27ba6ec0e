"""RL² and E-RL² on sb3-contrib's recurrent PPO."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any, ClassVar, TypeVar, cast

import torch as th
from sb3_contrib import RecurrentPPO
from sb3_contrib.common.recurrent.buffers import RecurrentRolloutBuffer
from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback, ConvertCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.vec_env import VecEnv, VecMonitor

from sb3_meta.common.callbacks import MetaEvalCallback
from sb3_meta.common.checkpoint import CheckpointMixin, EnvSource
from sb3_meta.common.evaluation import Family, MetaEvalReport
from sb3_meta.common.held_out import HELD_OUT_TASK_SEED, draw_held_out_tasks
from sb3_meta.common.threads import check_thread_count, with_training_threads
from sb3_meta.common.type_aliases import EnvSpec
from sb3_meta.common.validation import check_hyperparameters, check_minibatch, check_total_timesteps
from sb3_meta.common.wrappers import VecExploreRewardMask, make_trial_vec_env, without_reward_mask
from sb3_meta.rl2.buffers import PackedRecurrentRolloutBuffer
from sb3_meta.rl2.checks import (
    RL2_RULES,
    EnvArg,
    check_recurrent_policy,
    check_trial_env,
    check_trial_hyperparameters,
    is_env_factory,
    is_monitored,
    with_critic_memory,
    with_fused_adam,
)
from sb3_meta.rl2.collection import collect_rollouts_fused, fused_collection_applies
from sb3_meta.rl2.evaluation import EVAL_TRIAL_SEED, run_trials, trial_report
from sb3_meta.rl2.policies import CnnLstmPolicy, MlpLstmPolicy, MultiInputLstmPolicy
from sb3_meta.rl2.training import packed_training_applies, train_packed

SelfRL2 = TypeVar("SelfRL2", bound="RL2")
MAX_EVAL_ENVS = 64


class RL2(CheckpointMixin, RecurrentPPO):
    """RL² (Duan et al., 2016), as studied by Stadie, Yang et al. (2018), "Some Considerations on Learning to
    Explore via Meta-Reinforcement Learning", Sec. 3.3: an LSTM policy trained with PPO on whole trials.

    The policy reads x_t = [o_t, a_{t−1}, r_{t−1}, d_{t−1}] (the paper's RL² input; d marks an inner episode
    boundary) and carries its hidden state h_{t+1} = C(x_t, h_t) across the ``episodes_per_trial`` episodes of
    one task; a trial wrapper (:class:`~sb3_meta.TrialWrapper`) reports "done" only at the trial's end, so
    that sb3-contrib's ``RecurrentPPO`` resets the state, cuts its sequences and its GAE only between trials.
    The meta-objective is the expected trial return, Σ over the trial's steps of γ^t r_t.

    Defaults: the paper's Appendix B values where they work (β = 1e-3, GAE λ = 0.997, clip 0.2, entropy
    1e-3, max grad norm 1.0, 64 parallel samplers in its 40–128), with two exceptions. The value baseline is
    on (``vf_coef=0.5``, paper: 0, "value baseline disabled"): PPO's advantages then come from a critic that
    is never fitted, a random baseline, and the critic is what lets the long 5-episode trials (up to 500
    steps at γ = 0.99) be credited with low variance. And the critic has memory: it reads the actor's LSTM
    (``shared_lstm=True``; its value loss does not train the LSTM), as the value of a step of a trial depends
    on what the trial has revealed so far; a critic LSTM of its own (``enable_critic_lstm=True``) doubles the
    LSTM cost. The rollout shape (64 envs x 128 steps, minibatches of 2,048 steps) was chosen by measurement
    and a learning check (see the package README, "Speed"). With krazy_gym's batched envs, ``n_envs=256,
    n_steps=32`` runs about 1.3x faster and learned no worse on Krazy World and Krazy Maze
    (``results/rl2_shape_check``). It is not the default, because 256 per-env Python envs (MuJoCo, Meta-World)
    mostly cost memory. 4 epochs is a middle value of the paper's 1–20 meta gradient steps (not tuned).

    Training runs two fast paths, both tested equal to sb3-contrib's (:mod:`sb3_meta.rl2.policies`): the
    updates see the real steps only (:class:`~sb3_meta.rl2.buffers.PackedRecurrentRolloutBuffer`, no padding),
    and collection runs one fused LSTM step per env step. Truncated backpropagation: a sequence is cut at
    each trial start, at the rollout's end and at minibatch boundaries; a sequence cut inside a trial starts
    from the LSTM state recorded during collection (sb3-contrib's rule), so the trial's memory is carried into
    the next rollout and minibatch, and only the gradient stops at the cut. ``n_steps`` may therefore be
    shorter than a trial.

    :param policy: ``"MlpLstmPolicy"`` (flat observations), ``"CnnLstmPolicy"`` (images) or
        ``"MultiInputLstmPolicy"`` (dict observations), or a ``RecurrentActorCriticPolicy`` subclass
    :param env: an env id (krazy_gym ids use the batched Krazy World env), a callable returning an env of the
        task-distribution protocol, a ``VecEnv`` of ``TrialWrapper`` envs, or a ``TrialWrapper`` env
    :param episodes_per_trial: inner episodes per trial (paper: 5)
    :param explore_episodes: the first ``explore_episodes`` episodes of each trial are explore episodes
        (paper: 3); evaluation reports their mean return apart from the exploit episodes'. RL² learns from
        all rewards; ``ERL2`` masks the explore episodes' rewards.
    :param n_envs: number of parallel trial envs built from an env id or callable (paper: 40–128 samplers)
    :param learning_rate: Adam step size, or a schedule of the remaining progress (paper's β: 1e-3)
    :param n_steps: steps per sub-env per update (a rollout holds ``n_steps * n_envs`` steps)
    :param batch_size: minibatch size (in steps)
    :param n_epochs: PPO epochs over each rollout
    :param gamma: discount factor, applied across the episodes of a trial
    :param gae_lambda: GAE λ (paper: 0.997); returns and advantages run to the end of the trial
    :param clip_range: PPO clipping parameter (paper: 0.2), or a schedule
    :param clip_range_vf: clipping of the value-function update, or None
    :param normalize_advantage: whether to normalise advantages per minibatch
    :param ent_coef: entropy bonus coefficient (paper: 1e-3)
    :param vf_coef: value loss coefficient (paper: 0, value baseline disabled; see above why not here)
    :param max_grad_norm: gradient-norm clipping (paper: 0.9–1.0)
    :param use_sde: generalised state-dependent exploration (continuous actions)
    :param sde_sample_freq: resampling period of the gSDE noise (-1: once per rollout)
    :param target_kl: stop an update's epochs early past this KL divergence (None: never)
    :param eval_freq: every ``eval_freq`` env steps, evaluate on ``n_eval_tasks`` fixed held-out tasks (one
        trial each, see ``evaluate_meta_policy``) and log ``eval/explore_return``, ``eval/exploit_return``,
        ``eval/gap`` and the Krazy World heuristics; 0 or None turns it off (the paper evaluates after every
        update, ``n_steps * n_envs``). Needs the env as an id or callable (it builds the test envs from it).
    :param n_eval_tasks: number of held-out test tasks (paper: 64)
    :param eval_task_seed: seed of the fresh env whose task stream the held-out tasks are drawn from, once
        (:func:`~sb3_meta.common.held_out.draw_held_out_tasks`); the default, ``HELD_OUT_TASK_SEED``, gives every
        algorithm and training seed the experiment's test tasks. Saved with the model as ``eval_tasks``
    :param env_kwargs: keyword arguments for the env made from an env id
    :param stats_window_size: window for the rollout logging (trial returns, trial lengths)
    :param tensorboard_log: tensorboard log folder (None: no tensorboard)
    :param policy_kwargs: keyword arguments of the policy (``lstm_hidden_size``, ``n_lstm_layers``, ...);
        unless it sets ``shared_lstm`` or ``enable_critic_lstm``, the critic reads the actor's LSTM; unless it sets
        ``optimizer_class`` or ``optimizer_kwargs``, the optimizer is torch's fused Adam (SB3's Adam, ``eps=1e-5``,
        in one kernel)
    :param verbose: 0 silent, 1 info, 2 debug
    :param seed: seed of the random generators (sub-env ``i`` of a built env gets ``seed + i``)
    :param device: torch device
    :param n_threads: torch intra-op threads during ``learn()`` and the evaluation; the caller's count is
        restored afterwards. ``None``: 1 on CPU for a policy under a million parameters (more threads only slow
        these small networks down), torch's setting otherwise (see :mod:`sb3_meta.common.threads`)
    :param _init_setup_model: whether to build the networks now
    """

    family: ClassVar[Family] = "rl2"
    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpLstmPolicy": MlpLstmPolicy,
        "CnnLstmPolicy": CnnLstmPolicy,
        "MultiInputLstmPolicy": MultiInputLstmPolicy,
    }

    def __init__(
        self,
        policy: str | type[RecurrentActorCriticPolicy],
        env: EnvArg,
        episodes_per_trial: int = 5,
        explore_episodes: int = 3,
        n_envs: int = 64,
        learning_rate: float | Schedule = 1e-3,
        n_steps: int = 128,
        batch_size: int | None = 2048,
        n_epochs: int = 4,
        gamma: float = 0.99,
        gae_lambda: float = 0.997,
        clip_range: float | Schedule = 0.2,
        clip_range_vf: float | Schedule | None = None,
        normalize_advantage: bool = True,
        ent_coef: float = 1e-3,
        vf_coef: float = 0.5,
        max_grad_norm: float = 1.0,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        target_kl: float | None = None,
        eval_freq: int | None = 100_000,
        n_eval_tasks: int = 64,
        eval_task_seed: int = HELD_OUT_TASK_SEED,
        env_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        n_threads: int | None = None,
        _init_setup_model: bool = True,
    ) -> None:
        check_thread_count(n_threads)
        self.n_threads = n_threads
        self._check_policy(policy)
        self.episodes_per_trial = episodes_per_trial
        self.explore_episodes = explore_episodes
        self._check_trial_hyperparameters()
        arguments = dict(locals())
        check_hyperparameters(arguments, RL2_RULES)
        rollout_envs = n_envs if env is None or is_env_factory(env) else getattr(env, "num_envs", 1)
        check_minibatch(batch_size, n_steps, rollout_envs, normalize_advantage)
        self.eval_freq = eval_freq
        self.n_eval_tasks = n_eval_tasks
        self.eval_task_seed = eval_task_seed
        self.env_kwargs = env_kwargs
        self.env_source = EnvSource.of(env, env_kwargs)
        self.eval_tasks: list[Any] | None = None
        self.eval_history: list[tuple[int, MetaEvalReport]] = []
        self._env_cache: dict[Any, VecEnv] = {}
        if self.env_source is not None:
            env = make_trial_vec_env(self.env_source.env, n_envs, episodes_per_trial, seed=seed, env_kwargs=env_kwargs)
        super().__init__(
            policy,
            env,  # type: ignore[arg-type]
            learning_rate=learning_rate,
            n_steps=n_steps,
            batch_size=batch_size,
            n_epochs=n_epochs,
            gamma=gamma,
            gae_lambda=gae_lambda,
            clip_range=clip_range,
            clip_range_vf=clip_range_vf,
            normalize_advantage=normalize_advantage,
            ent_coef=ent_coef,
            vf_coef=vf_coef,
            max_grad_norm=max_grad_norm,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            target_kl=target_kl,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=self._with_optimizer(with_critic_memory(policy_kwargs)),
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
        )

    @classmethod
    def _check_policy(cls, policy: Any) -> None:
        check_recurrent_policy(cls.__name__, cls.policy_aliases, policy)

    @classmethod
    def check_arguments(cls, policy: str | type[RecurrentActorCriticPolicy] = "MlpLstmPolicy", **kwargs: Any) -> None:
        """Raise the ``ValueError`` that ``cls(policy, env_id, **kwargs)`` would raise for these constructor
        arguments, without making an env or a network (an experiment checks all its runs this way before it
        starts any)."""
        cls(policy, None, _init_setup_model=False, **kwargs)

    def _check_trial_hyperparameters(self) -> None:
        check_trial_hyperparameters(self.episodes_per_trial, self.explore_episodes)

    def _check_trial_env(self, venv: VecEnv) -> None:
        check_trial_env(
            type(self).__name__,
            venv,
            self.episodes_per_trial,
            self.observation_space,
            self.policy_class,
            self.policy_kwargs,
        )

    def _reward_mask_episodes(self) -> int:
        """Number of leading episodes per trial whose rewards the learner sees as zero (0 in RL²)."""
        return 0

    def _with_reward_mask(self, venv: VecEnv) -> VecEnv:
        venv = without_reward_mask(venv)
        masked = self._reward_mask_episodes()
        return VecExploreRewardMask(venv, masked) if masked > 0 else venv

    @staticmethod
    def _wrap_env(env: GymEnv, verbose: int = 0, monitor_wrapper: bool = True) -> VecEnv:
        venv = BaseAlgorithm._wrap_env(env, verbose, monitor_wrapper)
        return venv if is_monitored(venv) else VecMonitor(venv)

    @with_training_threads
    def _setup_model(self) -> None:
        self._check_trial_hyperparameters()
        if self.env is not None:
            self._check_trial_env(self.env)
            self.env = self._with_reward_mask(self.env)
        super()._setup_model()
        buffer = self.rollout_buffer
        if self._packed_training() and type(buffer) is RecurrentRolloutBuffer:
            self.rollout_buffer = PackedRecurrentRolloutBuffer(
                self.n_steps,
                self.observation_space,
                self.action_space,
                buffer.hidden_state_shape,
                self.device,
                gamma=self.gamma,
                gae_lambda=self.gae_lambda,
                n_envs=self.n_envs,
            )

    #: False turns the fast paths off (sb3-contrib's collection and training, SB3's Adam; the benchmark's "old" path)
    _fast_paths: ClassVar[bool] = True

    @classmethod
    def _with_optimizer(cls, policy_kwargs: dict[str, Any]) -> dict[str, Any]:
        return with_fused_adam(policy_kwargs) if cls._fast_paths else policy_kwargs

    def _packed_training(self) -> bool:
        return packed_training_applies(self)

    def collect_rollouts(
        self, env: VecEnv, callback: BaseCallback, rollout_buffer: RolloutBuffer, n_rollout_steps: int
    ) -> bool:
        """sb3-contrib's ``collect_rollouts``, with the policy's fused step where it applies
        (:mod:`sb3_meta.rl2.collection`; same buffer contents, same random draws, tested)."""
        if fused_collection_applies(self):
            return collect_rollouts_fused(self, env, callback, rollout_buffer, n_rollout_steps)
        return super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps)

    def train(self) -> None:
        """sb3-contrib's PPO update; with the packed buffer, on the real steps only (:mod:`sb3_meta.rl2.training`;
        same losses, tested)."""
        if isinstance(self.rollout_buffer, PackedRecurrentRolloutBuffer) and self._packed_training():
            train_packed(self)
        else:
            super().train()

    def set_env(self, env: EnvArg, force_reset: bool = True) -> None:
        if is_env_factory(env):
            self.env_source = EnvSource.of(env, self.env_kwargs)
            self._env_cache = {}
            env = make_trial_vec_env(
                cast(EnvSpec, env), self.n_envs, self.episodes_per_trial, self.seed, self.env_kwargs
            )
        super().set_env(env, force_reset=force_reset)  # type: ignore[arg-type]
        assert self.env is not None
        self._check_trial_env(self.env)
        self.env = self._with_reward_mask(self.env)

    @with_training_threads
    def learn(
        self: SelfRL2,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfRL2:
        check_total_timesteps(total_timesteps)
        if self.eval_freq and self.env_spec is None:
            warnings.warn(
                f"{type(self).__name__} got an env instance, from which it cannot build test envs: the periodic "
                "held-out evaluation is off (pass eval_freq=0 to silence this; evaluate_meta_policy(model, tasks, "
                "eval_env=...) still works)"
            )
        elif self.eval_freq:
            callbacks: list[BaseCallback] = [MetaEvalCallback(self.eval_freq, verbose=self.verbose)]
            if isinstance(callback, list):
                callbacks += callback
            elif isinstance(callback, BaseCallback):
                callbacks.append(callback)
            elif callback is not None:
                callbacks.append(ConvertCallback(callback))
            callback = callbacks
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name or type(self).__name__,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def held_out_tasks(self) -> list[Any]:
        """The ``n_eval_tasks`` held-out test tasks, drawn once from ``eval_task_seed`` (saved with the model)."""
        if self.eval_tasks is None:
            if self.env_spec is None:
                raise ValueError(
                    "Held-out tasks are drawn from the env id or callable the model was made with; this model got "
                    "an env instance: set model.eval_tasks, or call evaluate_meta_policy(model, tasks, eval_env=...)"
                )
            self.eval_tasks = draw_held_out_tasks(
                self.env_spec, self.n_eval_tasks, self.eval_task_seed, self.env_kwargs
            )
        return self.eval_tasks

    def _eval_env(self, n_envs: int) -> VecEnv:
        if self.env_spec is None:
            raise ValueError(
                "Evaluation builds its trial envs from the env id or callable the model was made with; this model "
                "got an env instance: pass eval_env=<a VecEnv of TrialWrapper envs, without reward mask>"
            )
        spec = self.env_spec

        def build() -> VecEnv:
            return self._wrap_env(make_trial_vec_env(spec, n_envs, self.episodes_per_trial, env_kwargs=self.env_kwargs))

        return self._cached_env(("trials", n_envs), build)

    @with_training_threads
    def _evaluate_meta_policy(
        self, tasks: Sequence[Any], deterministic: bool = False, eval_env: VecEnv | None = None, seed: int | None = None
    ) -> MetaEvalReport:
        """One whole trial per task with the hidden state carried (``evaluate_meta_policy``'s RL² part).

        :param tasks: the held-out tasks, one trial each
        :param deterministic: most likely actions instead of sampled ones (sampling is RL²'s exploration)
        :param eval_env: a ``VecEnv`` of trial envs (no reward mask) to run the trials in (as a queue, see
            :func:`~sb3_meta.rl2.evaluation.run_trials`); by default built from the model's env id or callable,
            up to 64 sub-envs
        :param seed: seed of the trial envs' own randomness (default
            :data:`~sb3_meta.rl2.evaluation.EVAL_TRIAL_SEED`, the same at every evaluation)
        """
        tasks = list(tasks)
        if not tasks:
            raise ValueError("evaluate_meta_policy needs at least one task")
        venv = eval_env if eval_env is not None else self._eval_env(min(len(tasks), MAX_EVAL_ENVS))
        seed = EVAL_TRIAL_SEED if seed is None else seed
        returns, stats, successes = run_trials(self, venv, tasks, deterministic, seed)
        return trial_report(returns, stats, self.explore_episodes, successes)

    def _set_loaded_env(self, env: Any) -> None:
        if not is_env_factory(env):
            env = self._wrap_env(env, self.verbose)
            self.n_envs = env.num_envs
        self.set_env(env, force_reset=False)


class ERL2(RL2):
    """E-RL² (Stadie, Yang et al., 2018, Sec. 3.3): RL² whose gradient ignores the explore episodes' rewards.

    The forward pass is RL²'s (the policy sees every reward in its input), but the returns and advantages the
    learner uses are computed from R(x_i) = Σ_{j≥i} γ^{j−i} r_j · χ_E(x_j), with χ_E = 0 in the first
    ``explore_episodes`` episodes of each trial and 1 in the exploit episodes: the explore episodes are
    credited only through the exploit rewards they lead to. The mask is a ``VecExploreRewardMask`` outside the
    trial envs and their monitor, so the logged returns stay the true ones; it is installed whenever the
    model is set up, so a loaded ``ERL2`` masks as the saved one did. ``explore_episodes=0`` is plain RL².
    All parameters are :class:`RL2`'s.
    """

    def _reward_mask_episodes(self) -> int:
        return int(self.explore_episodes)
