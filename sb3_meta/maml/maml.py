"""MAML for reinforcement learning (Finn et al. 2017) on Stable-Baselines3's plumbing: the constructor, the
model's set-up and what it saves. The training loop is :class:`~sb3_meta.maml.training.MetaTraining`, the
inner update and the meta-objective :class:`~sb3_meta.maml.meta_gradient.MetaGradientMixin`, the argument
checks :mod:`sb3_meta.maml.hyperparameters`."""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import (
    ActorCriticCnnPolicy,
    ActorCriticPolicy,
    BasePolicy,
    MultiInputActorCriticPolicy,
)
from stable_baselines3.common.type_aliases import Schedule

from sb3_meta.common.evaluation import Family, MetaEvalReport
from sb3_meta.common.functional import (
    ActionDistribution,
    PolicyOutputs,
    adapted_parameter_names,
)
from sb3_meta.common.held_out import HELD_OUT_TASK_SEED
from sb3_meta.common.threads import check_thread_count, with_training_threads
from sb3_meta.common.timing import SectionTimer
from sb3_meta.common.validation import Check, check_hyperparameters
from sb3_meta.maml.hyperparameters import (
    MAML_RULES,
    check_feed_forward_policy,
    inner_lr_mode,
    resolve_envs_per_task,
)
from sb3_meta.maml.objective import AdvantageEstimator, FirstEpisodeAdvantages
from sb3_meta.maml.sampling import TaskSampler
from sb3_meta.maml.training import TIMED_SECTIONS, MetaTraining


class MAML(MetaTraining):
    """Model-Agnostic Meta-Learning for RL (Finn et al. 2017), as described in Stadie, Yang et al., "Some
    Considerations on Learning to Explore via Meta-Reinforcement Learning" (2018), Section 3. It ascends the
    post-update return J(θ) = E_task E_{τ̄∼π_θ} E_{τ∼π_U(θ,τ̄)} R(τ) with the left term of Eq. 4, which treats
    the inner update U as deterministic. :class:`~sb3_meta.EMAML` adds the right term.

    One meta-iteration: ``n_tasks`` tasks; per task a fresh pre-update batch of ``n_steps_per_task`` steps,
    ``inner_steps`` differentiable SGD steps of ``inner_algo`` (all tasks batched with ``torch.func``), a
    post-update batch under the adapted parameters, then ``meta_steps`` epochs of ``meta_algo`` with Adam,
    differentiating through the inner update. ``num_timesteps`` counts pre- and post-update steps.

    :param policy: ``"MlpPolicy"``, ``"CnnPolicy"``, ``"MultiInputPolicy"`` or an ``ActorCriticPolicy`` class (a
        recurrent policy is refused with a pointer to :class:`~sb3_meta.RL2`)
    :param env: a registered env id (``"module:Id"`` too), a callable making one env, or a ``VecEnv`` of
        ``n_tasks * envs_per_task`` sub-envs; ``env.unwrapped`` must have ``sample_tasks(n)`` and ``set_task``
    :param n_tasks: tasks per meta-iteration (paper: 32)
    :param n_steps_per_task: env steps per task of each pre-update batch and of the post-update batch
        (paper: 500); each sub-env runs ``n_steps_per_task // envs_per_task`` of them
    :param envs_per_task: parallel sub-envs per task; default 4 (128 envs at 32 tasks, the top of the paper's
        40-128 samplers), which keeps a Krazy World episode mostly inside one batch while cutting Python steps
        4-fold; with ``pre_update_episodes`` it defaults to (and must equal) ``pre_update_episodes``
    :param pre_update_episodes: the per-task pre-update sampling budget counted in episodes, E (the paper's
        "fewer than 10 trajectories"); ``None`` (default): the inner update uses every step of the batch. When
        set, each task runs E sub-envs (``envs_per_task = E``) of ``n_steps_per_task // E`` steps each, and the
        inner update uses only the *first* episode of each sub-env (cut at the batch end if it is longer), so
        every task adapts on exactly E trajectories. The steps after a sub-env's first episode are still sampled
        and counted in ``num_timesteps`` (and, as independent samples, are left in E-MAML's term, which they do
        not bias); choose ``n_steps_per_task // E`` close to the env's typical episode length (Krazy World's
        energy budget of 12 ends most episodes within 12 steps) to waste few. The post-update batch is the
        whole ``n_steps_per_task`` steps. ``n_steps_per_task`` must be a multiple of E
    :param inner_algo: inner loss, ``"vpg"`` (mean over the task's batch of −log π·Â) or ``"ppo"`` (clipped
        surrogate, ratio against the sampling parameters)
    :param inner_lr: inner SGD step size α. Tuned: 0.5. With the paper's 0.01 one step barely moves the policy
        on Krazy World (post-update return = pre-update return); over 2M steps 0.1 / 0.25 / 0.5 / 1.0 reached
        about 0.15 / 0.22 / 0.30 / 0.29 post-update goals per episode on held-out tasks
    :param inner_steps: inner gradient steps (paper: 1)
    :param learn_inner_lr: learn the inner step size with the meta-update, starting at ``inner_lr``:
        ``"scalar"`` (one α for every parameter), ``"tensor"`` or ``True`` (one α per parameter tensor) or
        ``"parameter"`` (one α per scalar parameter, Meta-SGD, Li et al. 2017); ``False`` (default): fixed α.
        The learned values are ``inner_lr_values`` (flat), logged as their mean ``train/inner_lr``
    :param first_order: drop the second-order terms (the Jacobian of U) from the meta-gradient
    :param simple_sampling: reuse the first pre-update batch for every inner step instead of sampling a fresh
        batch under each θ_k (the paper's option for an inner PPO)
    :param meta_algo: outer loss on the post-update batch, ``"ppo"`` (default, the paper's) or ``"vpg"``
    :param learning_rate: Adam step size β of the meta-update (paper: 1e-3), or a schedule
    :param meta_steps: epochs of the meta-update over the same data, each re-running the inner update from the
        current θ on the same pre-update batches; more than 1 needs ``meta_algo="ppo"`` (paper: 1-20, and 1 in
        its experiments; 5 made Krazy World training collapse after about 1.5M steps)
    :param clip_range: PPO clip range ε, inner and outer (paper: 0.2)
    :param ent_coef: entropy bonus of the meta loss, on the post-update policy (paper: 1e-3)
    :param vf_coef: weight of the critic's squared error in the meta loss; used only with
        ``baseline="critic"`` (the paper disables the value baseline, its vf coef 0)
    :param gamma: discount factor (paper: tuned in 0-1; 0.99 here)
    :param gae_lambda: GAE λ (paper: 0.997); 1 gives discounted returns minus the baseline
    :param baseline: ``"none"``, ``"linear"`` (a linear-feature baseline fitted per task, default, as MAML
        and ProMP) or ``"critic"`` (the policy's value head, trained with ``vf_coef``)
    :param normalize_advantage: normalise advantages per task batch (never across tasks)
    :param max_grad_norm: clipping of the meta-gradient's norm (paper: 0.9-1.0); ``None``: off
    :param inner_max_grad_norm: per-task clipping of the inner gradient's norm; ``None`` (default): off
    :param exploration_weight: λ of the E-MAML term; 0 in MAML, use :class:`~sb3_meta.EMAML` otherwise
    :param eval_freq: every this many env steps, evaluate on ``n_eval_tasks`` held-out tasks (the paper's
        test protocol, one inner step) and log ``eval/*``; 0 turns it off
    :param n_eval_tasks: held-out tasks, drawn once from a separate seed (paper: 64)
    :param eval_task_seed: seed of the fresh env whose task stream the held-out tasks are drawn from, once
        (:func:`~sb3_meta.common.held_out.draw_held_out_tasks`); the default, ``HELD_OUT_TASK_SEED``, gives every
        algorithm and training seed the experiment's test tasks. Saved with the model as ``eval_tasks``
    :param stats_window_size: window of the rollout logging averages
    :param tensorboard_log: log folder for TensorBoard
    :param policy_kwargs: keyword arguments of the policy class
    :param verbose: 0 none, 1 training information, 2 debug
    :param seed: seed of the pseudo-random generators
    :param device: torch device
    :param n_threads: torch intra-op threads during ``learn()``, ``adapt()``, ``estimate_meta_gradient()`` and
        the evaluation; the caller's count is restored afterwards. ``None``: 1 on CPU for a policy under a
        million parameters (more threads only slow these small networks down), torch's setting otherwise
        (see :mod:`sb3_meta.common.threads`)
    :param _init_setup_model: build the networks on construction
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": ActorCriticPolicy,
        "CnnPolicy": ActorCriticCnnPolicy,
        "MultiInputPolicy": MultiInputActorCriticPolicy,
    }
    policy: ActorCriticPolicy
    family: ClassVar[Family] = "maml"
    _allows_exploration: ClassVar[bool] = False
    #: the check of each argument (:data:`MAML_RULES`)
    _rules: ClassVar[dict[str, Check]] = MAML_RULES

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: Any,
        n_tasks: int = 32,
        n_steps_per_task: int = 500,
        envs_per_task: int | None = None,
        pre_update_episodes: int | None = None,
        inner_algo: str = "vpg",
        inner_lr: float = 0.5,
        inner_steps: int = 1,
        learn_inner_lr: bool | str = False,
        first_order: bool = False,
        simple_sampling: bool = False,
        meta_algo: str = "ppo",
        learning_rate: float | Schedule = 1e-3,
        meta_steps: int = 1,
        clip_range: float = 0.2,
        ent_coef: float = 1e-3,
        vf_coef: float = 0.5,
        gamma: float = 0.99,
        gae_lambda: float = 0.997,
        baseline: str = "linear",
        normalize_advantage: bool = True,
        max_grad_norm: float | None = 1.0,
        inner_max_grad_norm: float | None = None,
        exploration_weight: float = 0.0,
        eval_freq: int = 100_000,
        n_eval_tasks: int = 64,
        eval_task_seed: int = HELD_OUT_TASK_SEED,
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
        self._check_policy(policy)
        self.n_threads = n_threads
        self.n_tasks = n_tasks
        self.n_steps_per_task = n_steps_per_task
        self.pre_update_episodes = pre_update_episodes
        self.envs_per_task = resolve_envs_per_task(envs_per_task, pre_update_episodes, n_steps_per_task)
        self.inner_algo = inner_algo
        self.inner_lr = inner_lr
        self.inner_steps = inner_steps
        self.learn_inner_lr = learn_inner_lr
        self.first_order = first_order
        self.simple_sampling = simple_sampling
        self.meta_algo = meta_algo
        self.meta_steps = meta_steps
        self.clip_range = clip_range
        self.ent_coef = ent_coef
        self.vf_coef = vf_coef
        self.gamma = gamma
        self.gae_lambda = gae_lambda
        self.baseline = baseline
        self.normalize_advantage = normalize_advantage
        self.max_grad_norm = max_grad_norm
        self.inner_max_grad_norm = inner_max_grad_norm
        self.exploration_weight = exploration_weight
        self.eval_freq = eval_freq
        self.n_eval_tasks = n_eval_tasks
        self.eval_task_seed = eval_task_seed
        self.eval_tasks: list[Any] | None = None
        self.eval_history: list[tuple[int, MetaEvalReport]] = []
        self.env_source = None
        self._meta_algorithm = type(self).__name__  # checked by load()
        if _init_setup_model:
            # the arguments that BaseAlgorithm stores itself, checked with the others before it runs
            self._check_hyperparameters(
                {
                    "learning_rate": learning_rate,
                    "stats_window_size": stats_window_size,
                    "seed": seed,
                    "policy_kwargs": policy_kwargs,
                }
            )
        venv = None if env is None else self._make_meta_env(env, seed)
        super().__init__(
            policy=policy,
            env=venv,
            learning_rate=learning_rate,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            monitor_wrapper=False,
            seed=seed,
            supported_action_spaces=(spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary),
        )
        if _init_setup_model:
            self._setup_model()

    @classmethod
    def _check_policy(cls, policy: Any) -> None:
        check_feed_forward_policy(cls.__name__, policy, cls.policy_aliases)

    @classmethod
    def check_arguments(cls, policy: str | type[ActorCriticPolicy] = "MlpPolicy", **kwargs: Any) -> None:
        """Raise the ``ValueError`` that ``cls(policy, env, **kwargs)`` would raise for these constructor
        arguments, without making an env or a network (an experiment checks all its runs this way before it
        starts any)."""
        model = cls(policy, None, _init_setup_model=False, **kwargs)
        base = ("learning_rate", "stats_window_size", "seed", "policy_kwargs")
        model._check_hyperparameters({name: kwargs[name] for name in base if name in kwargs})

    def _check_hyperparameters(self, arguments: dict[str, Any]) -> None:
        """Check the hyperparameters set on ``self`` and ``arguments`` (the ones not set yet) against
        :data:`MAML_RULES`, then the rules that tie them together."""
        values = {name: getattr(self, name) for name in self._rules if hasattr(self, name)}
        check_hyperparameters({**values, **arguments}, self._rules)
        if self.n_steps_per_task < self.envs_per_task:
            raise ValueError(
                f"n_steps_per_task ({self.n_steps_per_task}) is smaller than envs_per_task ({self.envs_per_task}): "
                "every sub-env needs at least one step; raise n_steps_per_task or lower envs_per_task"
            )
        if self.meta_algo == "vpg" and self.meta_steps > 1:
            raise ValueError(
                f"meta_steps={self.meta_steps} with meta_algo='vpg': several meta gradient steps on the same data "
                "need PPO's ratio (paper, Appendix B); set meta_algo='ppo' or meta_steps=1"
            )
        if self.baseline == "critic" and not self.vf_coef > 0:
            raise ValueError("baseline='critic' trains the value head with vf_coef: set vf_coef > 0")
        if self.exploration_weight != 0 and not self._allows_exploration:
            raise ValueError("MAML has no exploration term: use EMAML(exploration_weight=...) for λ != 0")

    @with_training_threads
    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        if self.policy_kwargs.get("use_sde", False):
            raise ValueError("MAML does not support gSDE: drop use_sde from policy_kwargs")
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs
        )
        self.policy = self.policy.to(self.device)
        self._adapted_names = adapted_parameter_names(self.policy)
        self.inner_lr_values: th.Tensor | None = None
        mode = inner_lr_mode(self.learn_inner_lr)
        if mode is not None:
            named = dict(self.policy.named_parameters())
            sizes = {"scalar": 1, "tensor": len(self._adapted_names)}
            size = sizes.get(mode, sum(named[name].numel() for name in self._adapted_names))
            self.inner_lr_values = th.full((size,), float(self.inner_lr), device=self.device, requires_grad=True)
            self.policy.optimizer.add_param_group({"params": [self.inner_lr_values]})
        self._distribution = ActionDistribution(self.action_space)
        self._outputs = PolicyOutputs(self.policy, with_values=self.baseline == "critic")
        estimator = AdvantageEstimator(
            self.baseline,
            self.gamma,
            self.gae_lambda,
            self.normalize_advantage and self.pre_update_episodes is None,
            self.observation_space,
        )
        self._advantages: Any = (
            estimator
            if self.pre_update_episodes is None
            else FirstEpisodeAdvantages(estimator, self.normalize_advantage, self.envs_per_task)
        )
        self._sampler = TaskSampler(
            self._outputs,
            self._distribution,
            self.envs_per_task,
            self.n_steps_per_task // self.envs_per_task,
            bootstrap_gamma=self.gamma if self.baseline == "critic" else None,
        )
        seed = self.seed if self.seed is not None else int(np.random.default_rng().integers(2**31))
        self._generator = th.Generator(device=self.device).manual_seed(seed)
        self._eval_seed = seed + 1_000_003
        self._eval_generator = th.Generator(device=self.device).manual_seed(self._eval_seed)
        self._timer = SectionTimer(TIMED_SECTIONS)
        self._env_cache = {}

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            *("_outputs", "_sampler", "_distribution", "_advantages", "_generator", "_eval_generator"),
            *("_env_cache", "env_source", "_adapted_names", "_timer"),
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], (["inner_lr_values"] if self.inner_lr_values is not None else [])

    @property
    def inner_lrs(self) -> Any:
        """The learned inner step sizes in the layout of the inner update (``None`` with a fixed ``inner_lr``):
        a tensor of one α per adapted parameter tensor (``"scalar"``: the one α repeated), or, for
        ``"parameter"``, a list of tensors shaped like the adapted parameters."""
        values = self.inner_lr_values
        if values is None:
            return None
        n_tensors = len(self._adapted_names)
        if values.numel() == 1 and n_tensors != 1:
            return values.expand(n_tensors)
        if values.numel() == n_tensors:
            return values
        named = dict(self.policy.named_parameters())
        shapes = [named[name].shape for name in self._adapted_names]
        chunks = th.split(values, [math.prod(shape) for shape in shapes])
        return [chunk.reshape(shape) for chunk, shape in zip(chunks, shapes, strict=True)]

    @inner_lrs.setter
    def inner_lrs(self, value: Any) -> None:
        raise AttributeError("inner_lrs is a view of inner_lr_values: set inner_lr_values instead")
