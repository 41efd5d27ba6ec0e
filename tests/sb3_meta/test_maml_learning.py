"""Learning tests (slow: ``pytest -m slow tests/sb3_meta/test_maml_learning.py``).

After meta-training, one inner step on a held-out task must clearly beat the pre-update policy (the gap of
the paper), on the tiny task distributions of ``sb3_meta.common.envs`` and on Krazy World, where the
post-update score must also beat a uniform-random agent.
"""

from __future__ import annotations

import numpy as np
import pytest

from sb3_meta import EMAML, MAML, evaluate_meta_policy
from sb3_meta.common.env_util import make_task_vec_env
from sb3_meta.common.envs.maml_tasks import PointNavigationEnv, TwoArmedBanditEnv
from sb3_meta.maml.sampling import set_tasks

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("algo", [MAML, EMAML])
def test_bandit_post_update_finds_the_good_arm(algo: type[MAML]) -> None:
    model = algo("MlpPolicy", TwoArmedBanditEnv, n_tasks=16, n_steps_per_task=10, envs_per_task=10, seed=0, eval_freq=0)
    model.learn(30_000)
    report = evaluate_meta_policy(model, model.held_out_tasks())
    pre, post = report.pre_update_returns.mean(), report.post_update_returns.mean()  # type: ignore[union-attr]
    assert post > 0.9 and post - pre > 0.3, (pre, post)


def test_point_navigation_post_update_gets_closer_to_the_goal() -> None:
    model = MAML(
        "MlpPolicy",
        PointNavigationEnv,
        n_tasks=20,
        n_steps_per_task=200,
        envs_per_task=10,
        inner_lr=0.3,
        meta_steps=5,  # a dense reward: several PPO epochs per meta-batch are safe here and 5x faster
        seed=0,
        eval_freq=0,
    )
    before = evaluate_meta_policy(model, model.held_out_tasks())
    model.learn(200_000)
    after = evaluate_meta_policy(model, model.held_out_tasks())
    gap = after.post_update_returns.mean() - after.pre_update_returns.mean()  # type: ignore[union-attr]
    gain = after.post_update_returns.mean() - before.post_update_returns.mean()  # type: ignore[union-attr]
    assert gap > 1.5 and gain > 1.5, (gap, gain)


def uniform_random_goals(env_id: str, tasks: list, n_steps: int, seed: int = 0) -> float:
    """Goals per episode of a uniform-random agent on ``tasks`` (``n_steps`` steps per task)."""
    venv = make_task_vec_env(env_id, len(tasks), seed=seed)
    set_tasks(venv, tasks, 1)
    venv.reset()
    rng = np.random.default_rng(seed)
    goals = [[] for _ in tasks]
    for _ in range(n_steps):
        _, _, dones, infos = venv.step(rng.integers(0, 4, size=len(tasks)))
        for i in np.flatnonzero(dones):
            goals[i].append(infos[i]["episode_stats"]["goals"])
    return float(np.mean([np.mean(g) for g in goals]))


def test_krazy_world_post_update_beats_a_random_agent() -> None:
    model = EMAML("MlpPolicy", "KrazyWorld-v0", seed=0, eval_freq=0)
    tasks = model.held_out_tasks()
    before = evaluate_meta_policy(model, tasks)
    model.learn(2_000_000)
    after = evaluate_meta_policy(model, tasks)
    random_goals = uniform_random_goals("KrazyWorld-v0", tasks, model.n_steps_per_task)
    goals = after.heuristics["goals"]
    standard_error = goals.std() / np.sqrt(len(goals))
    assert goals.mean() > random_goals + 4 * standard_error, (goals.mean(), random_goals, standard_error)
    assert goals.mean() > before.heuristics["goals"].mean() + 0.03
    assert goals.mean() > after.pre_update_returns.mean()  # type: ignore[union-attr]
