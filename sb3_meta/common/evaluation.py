"""The paper's test protocol (Appendix C) on fixed held-out tasks, shared by every algorithm."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

HEURISTIC_KEYS = ("tile_types_visited", "death_tile_deaths", "goals")


@dataclass
class MetaEvalReport:
    """Results of :func:`evaluate_meta_policy`, one row per task in the order of ``tasks``.

    MAML family: ``pre_update_returns`` / ``post_update_returns`` (mean episode return before and after the
    inner update). RL² family: ``episode_returns`` ``[n_tasks, episodes_per_trial]`` plus the means over the
    explore and exploit episodes. ``heuristics`` holds, on Krazy World, the paper's three metrics per task
    (means over the evaluated episodes): ``tile_types_visited`` (fraction of the tile types present that the
    agent entered), ``death_tile_deaths`` (deaths on a death tile per episode) and ``goals`` (goals reached
    per episode); it is empty for envs that do not report ``episode_stats``.
    """

    pre_update_returns: np.ndarray | None = None
    post_update_returns: np.ndarray | None = None
    episode_returns: np.ndarray | None = None
    explore_returns: np.ndarray | None = None
    exploit_returns: np.ndarray | None = None
    heuristics: dict[str, np.ndarray] = field(default_factory=dict)


def heuristics_from_episode_stats(stats_per_task: Sequence[Sequence[dict[str, Any]]]) -> dict[str, np.ndarray]:
    """Average Krazy World's per-episode ``episode_stats`` over each task's episodes.

    :param stats_per_task: for each task, the ``info["episode_stats"]`` dicts of its evaluated episodes
    :return: ``{key: float array [n_tasks]}`` for the keys of :data:`HEURISTIC_KEYS`, or ``{}`` when no
        episode carried statistics (an env other than Krazy World)
    """
    if not stats_per_task or not all(stats_per_task):
        return {}
    return {
        key: np.array([np.mean([float(stats[key]) for stats in episodes]) for episodes in stats_per_task])
        for key in HEURISTIC_KEYS
    }


def evaluate_meta_policy(model: Any, tasks: Sequence[Any], **kwargs: Any) -> MetaEvalReport:
    """Run the paper's test protocol for ``model`` on fixed held-out ``tasks``.

    MAML / E-MAML: one inner update per task from fresh pre-update samples, then post-update sampling.
    RL² / E-RL²: one whole trial per task with the hidden state carried across its episodes.
    Keyword arguments go to the algorithm's own evaluation (for instance ``deterministic``).
    """
    evaluate = getattr(model, "_evaluate_meta_policy", None)
    if evaluate is None:
        raise TypeError(
            f"evaluate_meta_policy() needs an sb3_meta model (MAML, EMAML, RL2 or ERL2), got {type(model).__name__}"
        )
    return evaluate(list(tasks), **kwargs)
