"""The paper's test protocol (Appendix C) on fixed held-out tasks, shared by every algorithm, with its controls."""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch as th

HEURISTIC_KEYS = ("tile_types_visited", "death_tile_deaths", "goals")
#: trials per held-out task of ``evaluate_meta_policy`` by default, per family (RL²: a trial's return is noisy)
DEFAULT_TRIALS_PER_TASK = {"maml": 1, "rl2": 10}
#: episodes per held-out task of the random agent of ``evaluate_meta_policy(..., controls=True)``
RANDOM_EPISODES = 10


#: the two families of algorithms: ``"maml"`` (MAML, E-MAML: returns before and after the inner update) and
#: ``"rl2"`` (RL², E-RL²: returns of the explore and the exploit episodes of a trial)
Family = Literal["maml", "rl2"]
#: per family, the names of a report's returns before and after adaptation, as the report's attributes (with
#: ``_returns``), the logged ``eval/`` keys and the experiment's CSV columns (with ``_return``) call them
RETURN_NAMES: dict[str, tuple[str, str]] = {"maml": ("pre_update", "post_update"), "rl2": ("explore", "exploit")}


@dataclass
class MetaEvalReport:
    """Results of :func:`evaluate_meta_policy`, one row per task in the order of ``tasks``.

    Both families fill ``before_returns`` and ``adapted_returns`` (float arrays ``[n_tasks]``); the report knows
    its ``family`` and names them as the family does: ``pre_update_returns`` / ``post_update_returns`` (MAML
    family: mean episode return before and after the inner update) or ``explore_returns`` / ``exploit_returns``
    (RL² family: mean return of the first ``explore_episodes`` episodes of a trial, NaN when there are none, and
    of the rest). The other family's names raise ``AttributeError``. RL² family: ``episode_returns``
    ``[n_tasks, episodes_per_trial]`` (``None`` in the MAML family). ``heuristics`` holds, on Krazy World, the
    paper's three metrics per task (means over the evaluated post-update / exploit episodes):
    ``tile_types_visited`` (fraction of the tile types present that the agent entered), ``death_tile_deaths``
    (deaths on a death tile per episode) and ``goals`` (goals reached per episode), NaN for a task none of
    whose evaluated episodes ended (the MAML family's post-update batch can cut them all: Krazy World reports
    the statistics at an episode's end), which the means over tasks and trials leave out; it is empty for envs
    that do not report ``episode_stats``. ``success_rates`` (envs that report ``info["success"]``, such as Meta-World;
    ``None`` otherwise) is, per task, the fraction of the episodes after adaptation (post-update episodes, or a
    trial's exploit episodes) in which some step had ``info["success"]`` true. Every array is the mean over the
    ``trials_per_task`` trials (adaptations) of each task. :meth:`summary` gives the means over tasks that the
    callbacks log and the experiment records.

    With ``controls=True``: ``untrained`` is the report of the untrained control (a freshly initialised policy
    of the same architecture, put through the same adaptation), ``random_returns`` the mean episode return of a
    uniform-random agent per task (``None`` when the model cannot rebuild its env).
    """

    family: Family
    before_returns: np.ndarray
    adapted_returns: np.ndarray
    episode_returns: np.ndarray | None = None
    heuristics: dict[str, np.ndarray] = field(default_factory=dict)
    untrained: MetaEvalReport | None = None
    random_returns: np.ndarray | None = None
    success_rates: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.family not in RETURN_NAMES:
            raise ValueError(f"family must be one of {', '.join(map(repr, RETURN_NAMES))}, got {self.family!r}")
        self.before_returns = np.asarray(self.before_returns, dtype=np.float64)
        self.adapted_returns = np.asarray(self.adapted_returns, dtype=np.float64)
        if self.before_returns.ndim != 1 or self.before_returns.shape != self.adapted_returns.shape:
            raise ValueError(
                "before_returns and adapted_returns must be float arrays [n_tasks] of one length, got shapes "
                f"{self.before_returns.shape} and {self.adapted_returns.shape}"
            )

    def _named(self, family: str, index: int) -> np.ndarray:
        if self.family != family:
            name = RETURN_NAMES[family][index]
            raise AttributeError(
                f"a report of the {self.family!r} family has no {name}_returns (a {family!r}-family name): "
                f"use {RETURN_NAMES[self.family][index]}_returns, or before_returns / adapted_returns of both"
            )
        return self.adapted_returns if index else self.before_returns

    @property
    def pre_update_returns(self) -> np.ndarray:
        """MAML family: ``[n_tasks]`` mean episode return before the inner update (``before_returns``)."""
        return self._named("maml", 0)

    @property
    def post_update_returns(self) -> np.ndarray:
        """MAML family: ``[n_tasks]`` mean episode return after the inner update (``adapted_returns``)."""
        return self._named("maml", 1)

    @property
    def explore_returns(self) -> np.ndarray:
        """RL² family: ``[n_tasks]`` mean return of a trial's explore episodes (``before_returns``)."""
        return self._named("rl2", 0)

    @property
    def exploit_returns(self) -> np.ndarray:
        """RL² family: ``[n_tasks]`` mean return of a trial's exploit episodes (``adapted_returns``)."""
        return self._named("rl2", 1)

    @property
    def gap(self) -> np.ndarray:
        """``[n_tasks]``: the return after adaptation minus the return before (the paper's gap / jump start)."""
        return self.adapted_returns - self.before_returns

    @property
    def meta_learning_gain(self) -> np.ndarray:
        """``[n_tasks]``: return after adaptation minus the untrained control's after the same adaptation."""
        if self.untrained is None:
            raise ValueError("the report has no untrained control: call evaluate_meta_policy(..., controls=True)")
        return self.adapted_returns - self.untrained.adapted_returns

    @property
    def before_key(self) -> str:
        """The family's name of the mean return before adaptation: ``pre_update_return`` or ``explore_return``."""
        return f"{RETURN_NAMES[self.family][0]}_return"

    @property
    def adapted_key(self) -> str:
        """The family's name of the mean return after adaptation: ``post_update_return`` or ``exploit_return``."""
        return f"{RETURN_NAMES[self.family][1]}_return"

    def summary(self) -> dict[str, float]:
        """Means over tasks under the family's names: ``{before_key, adapted_key, "gap"}`` and one entry per
        heuristic, plus ``success_rate`` where the env reports success (what ``MetaEvalCallback`` logs under
        ``eval/`` and the experiment's CSV holds)."""
        before, after = float(self.before_returns.mean()), float(self.adapted_returns.mean())
        entries = {self.before_key: before, self.adapted_key: after, "gap": after - before}
        entries.update({key: float(_nanmean(values)) for key, values in self.heuristics.items()})
        if self.success_rates is not None:
            entries["success_rate"] = float(np.nanmean(self.success_rates))
        return entries


def heuristics_from_episode_stats(stats_per_task: Sequence[Sequence[dict[str, Any]]]) -> dict[str, np.ndarray]:
    """Average Krazy World's per-episode ``episode_stats`` over each task's episodes.

    :param stats_per_task: for each task, the ``info["episode_stats"]`` dicts of its evaluated episodes
    :return: ``{key: float array [n_tasks]}`` for the keys of :data:`HEURISTIC_KEYS`, NaN for a task without
        statistics (none of its episodes ended), or ``{}`` when no episode carried statistics (an env other than
        Krazy World)
    """
    if not any(stats_per_task):
        return {}
    return {
        key: np.array(
            [np.mean([float(stats[key]) for stats in episodes]) if episodes else np.nan for episodes in stats_per_task]
        )
        for key in HEURISTIC_KEYS
    }


def _nanmean(values: np.ndarray, axis: int | None = None) -> np.ndarray:
    """``np.nanmean`` that gives NaN for an all-NaN slice without a warning."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.asarray(np.nanmean(values, axis=axis))


def random_agent_returns(
    env: str | Callable[[], gym.Env] | Any,
    tasks: Sequence[Any],
    episodes_per_task: int,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A uniform-random agent on ``tasks``: per task, the mean return of its first ``episodes_per_task``
    episodes, and the Krazy World heuristics over them (``{}`` for other envs).

    :param env: a registered env id or a callable making one env of the task-distribution protocol
    """
    from sb3_meta.common.env_util import make_task_vec_env

    if episodes_per_task < 1:
        raise ValueError(f"episodes_per_task must be a positive integer, got {episodes_per_task!r}")
    venv = make_task_vec_env(env, len(tasks), seed=seed, env_kwargs=env_kwargs)
    for index, task in enumerate(tasks):
        venv.env_method("set_task", task, indices=[index])
    venv.reset()
    venv.action_space.seed(seed)
    running = np.zeros(len(tasks))
    returns: list[list[float]] = [[] for _ in tasks]
    stats: list[list[dict[str, Any]]] = [[] for _ in tasks]
    while min(len(values) for values in returns) < episodes_per_task:
        actions = np.array([venv.action_space.sample() for _ in tasks])
        _, rewards, dones, infos = venv.step(actions)
        running += rewards
        for index in np.flatnonzero(dones).tolist():
            if len(returns[index]) < episodes_per_task:
                returns[index].append(float(running[index]))
                if "episode_stats" in infos[index]:
                    stats[index].append(infos[index]["episode_stats"])
            running[index] = 0.0
    venv.close()
    return np.array([np.mean(values) for values in returns]), heuristics_from_episode_stats(stats)


def family_of(model: Any) -> Family:
    """The family of an sb3_meta model (its class attribute ``family``: ``"maml"`` or ``"rl2"``)."""
    family = getattr(model, "family", None)
    if family not in RETURN_NAMES:
        raise TypeError(f"expected an sb3_meta model (MAML, EMAML, RL2 or ERL2), got {type(model).__name__}")
    return family


@contextmanager
def untrained_weights(model: Any, seed: int, keep_inner_lr: bool = False) -> Iterator[None]:
    """Inside the block, ``model`` holds the weights that a fresh policy of its architecture gets from
    ``torch.manual_seed(seed)``, and its learned inner step sizes (if any) their starting value ``inner_lr``
    (with ``keep_inner_lr``: the learned values, to tell what the step size alone gives); its own weights, step
    sizes and random streams (torch's global one and the evaluation generator) are restored afterwards."""
    policy = model.policy
    saved = {name: value.detach().clone() for name, value in policy.state_dict().items()}
    lr_values = getattr(model, "inner_lr_values", None)
    saved_lrs = lr_values.detach().clone() if lr_values is not None else None
    generator = getattr(model, "_eval_generator", None)
    generator_state = generator.get_state() if generator is not None else None
    kwargs = dict(model.policy_kwargs)
    if getattr(model, "use_sde", False):
        kwargs["use_sde"] = True
    with th.random.fork_rng(devices=[]):
        th.manual_seed(seed)
        fresh = model.policy_class(model.observation_space, model.action_space, model.lr_schedule, **kwargs)
        policy.load_state_dict(fresh.state_dict())
        with th.no_grad():
            if lr_values is not None and not keep_inner_lr:
                lr_values.fill_(float(model.inner_lr))
        try:
            yield
        finally:
            policy.load_state_dict(saved)
            with th.no_grad():
                if lr_values is not None and saved_lrs is not None:
                    lr_values.copy_(saved_lrs)
            if generator is not None and generator_state is not None:
                generator.set_state(generator_state)


def _average_trials(report: MetaEvalReport, n_tasks: int, trials: int) -> MetaEvalReport:
    """A report over ``n_tasks * trials`` task-major rows averaged to one row per task."""

    def mean(values: np.ndarray) -> np.ndarray:
        return values.reshape(n_tasks, trials, *values.shape[1:]).mean(axis=1)

    return MetaEvalReport(
        family=report.family,
        before_returns=mean(report.before_returns),
        adapted_returns=mean(report.adapted_returns),
        episode_returns=None if report.episode_returns is None else mean(report.episode_returns),
        heuristics={key: _nanmean(value.reshape(n_tasks, trials), axis=1) for key, value in report.heuristics.items()},
        success_rates=None if report.success_rates is None else mean(report.success_rates),
    )


def _evaluate(model: Any, tasks: list[Any], trials: int, kwargs: dict[str, Any]) -> MetaEvalReport:
    repeated = [task for task in tasks for _ in range(trials)]
    report = model._evaluate_meta_policy(repeated, **kwargs)
    return report if trials == 1 else _average_trials(report, len(tasks), trials)


def evaluate_meta_policy(
    model: Any,
    tasks: Sequence[Any],
    trials_per_task: int | None = None,
    controls: bool = False,
    control_seed: int | None = None,
    random_episodes: int = RANDOM_EPISODES,
    **kwargs: Any,
) -> MetaEvalReport:
    """Run the paper's test protocol for ``model`` on fixed held-out ``tasks``.

    MAML / E-MAML: one inner update per task from fresh pre-update samples, then post-update sampling.
    RL² / E-RL²: one whole trial per task with the hidden state carried across its episodes.
    Keyword arguments go to the algorithm's own evaluation (for instance ``deterministic``).

    :param trials_per_task: independent trials (MAML family: adaptations from fresh samples) per task, whose
        results are averaged; default :data:`DEFAULT_TRIALS_PER_TASK` (1 for the MAML family, 10 for RL²)
    :param controls: also evaluate the controls: the untrained policy of the same architecture after the same
        adaptation (MAML family: the same inner step(s) at the same starting inner learning rate; RL² family: an
        untrained recurrent policy over the same trials), in ``report.untrained``, and a uniform-random agent
        over ``random_episodes`` episodes per task, in ``report.random_returns``
    :param control_seed: torch seed of the untrained control's initialisation (default: the model's seed, so
        the control is the run's own starting point up to SB3's seeding order; 0 without a seed)
    """
    evaluate = getattr(model, "_evaluate_meta_policy", None)
    if evaluate is None:
        raise TypeError(
            f"evaluate_meta_policy() needs an sb3_meta model (MAML, EMAML, RL2 or ERL2), got {type(model).__name__}"
        )
    tasks = list(tasks)
    if not tasks:
        raise ValueError("evaluate_meta_policy: tasks is empty; pass at least one held-out task")
    trials = DEFAULT_TRIALS_PER_TASK[family_of(model)] if trials_per_task is None else trials_per_task
    if isinstance(trials, bool) or not isinstance(trials, int | np.integer) or trials < 1:
        raise ValueError(f"trials_per_task must be a positive integer, got {trials_per_task!r}")
    report = _evaluate(model, tasks, int(trials), kwargs)
    if controls:
        seed = control_seed if control_seed is not None else (model.seed if model.seed is not None else 0)
        with untrained_weights(model, seed):
            report.untrained = _evaluate(model, tasks, int(trials), kwargs)
        env = model.env_spec
        if env is not None:
            report.random_returns, _ = random_agent_returns(
                env, tasks, random_episodes, env_kwargs=getattr(model, "env_kwargs", None)
            )
    return report
