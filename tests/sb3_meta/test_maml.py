"""MAML / EMAML as SB3 algorithms: running, counting, callbacks, logging, policies, save/load, determinism."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, LogEveryNTimesteps
from stable_baselines3.common.logger import KVWriter, Logger

from sb3_meta import EMAML, MAML, evaluate_meta_policy
from sb3_meta.common.envs.maml_tasks import PointNavigationEnv, TwoArmedBanditEnv, TwoArmedBanditVecEnv

ALGOS = [MAML, EMAML]
TINY = {"n_tasks": 2, "n_steps_per_task": 8, "envs_per_task": 2, "eval_freq": 0, "meta_steps": 2}


def tiny(algo: type[MAML]) -> dict[str, Any]:
    """TINY for ``algo``: E-MAML's term is not importance-weighted, so EMAML needs ``meta_steps=1``."""
    return {**TINY, "meta_steps": 1} if algo is EMAML else TINY


def bandit() -> TwoArmedBanditEnv:
    return TwoArmedBanditEnv()


class MemoryWriter(KVWriter):
    def __init__(self) -> None:
        self.dumps: list[dict[str, Any]] = []

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, Any], step: int = 0) -> None:
        self.dumps.append(dict(key_values))


def memory_logger() -> tuple[Logger, MemoryWriter]:
    writer = MemoryWriter()
    return Logger(folder=None, output_formats=[writer]), writer


class RecordingCallback(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.start_total: int | None = None
        self.steps = 0
        self.dones_seen = 0
        self.rollouts = 0

    def _on_training_start(self) -> None:
        self.start_total = self.locals["total_timesteps"]

    def _on_rollout_start(self) -> None:
        self.rollouts += 1

    def _on_step(self) -> bool:
        self.steps += 1
        assert len(self.locals["infos"]) == self.training_env.num_envs
        self.dones_seen += int(np.sum(self.locals["dones"]))
        return True


@pytest.mark.parametrize("algo", ALGOS)
def test_learn_counts_every_env_step_and_calls_back(algo: type[MAML]) -> None:
    model = algo("MlpPolicy", bandit, inner_steps=2, seed=0, **tiny(algo))
    callback = RecordingCallback()
    model.learn(100, callback=callback)
    per_iteration = 2 * 8 * 3  # two pre-update batches (inner_steps=2) and the post-update one
    assert model.num_timesteps == 3 * per_iteration  # the first multiple of 48 >= 100
    assert callback.start_total == 100
    assert callback.steps == model.num_timesteps // model.env.num_envs
    assert callback.dones_seen == model.num_timesteps  # horizon 1: every step ends an episode
    assert callback.rollouts == 3


def test_simple_sampling_reuses_the_first_batch() -> None:
    model = MAML("MlpPolicy", bandit, inner_steps=3, simple_sampling=True, inner_algo="ppo", seed=0, **TINY)
    model.learn(1)
    assert model.num_timesteps == 2 * 8 * 2


@pytest.mark.parametrize("algo", ALGOS)
def test_logs_the_meta_rl_quantities(algo: type[MAML]) -> None:
    model = algo("MlpPolicy", bandit, learn_inner_lr=True, seed=0, **tiny(algo))
    logger, writer = memory_logger()
    model.set_logger(logger)
    model.learn(64, log_interval=1)
    logged = writer.dumps[-1]
    for key in (
        "rollout/pre_update_return",
        "rollout/post_update_return",
        "train/inner_loss",
        "train/meta_loss",
        "train/inner_lr",
        "time/sampling_s",
        "time/inner_update_s",
        "time/meta_update_s",
        "time/fps",
        "rollout/ep_rew_mean",
    ):
        assert key in logged, key
    assert ("train/exploration_term" in logged) == (algo is EMAML)


def test_progress_bar_dump_logs_and_stopping_callbacks() -> None:
    model = EMAML("MlpPolicy", bandit, seed=0, **tiny(EMAML))
    model.learn(64, callback=LogEveryNTimesteps(n_steps=16), progress_bar=True)
    assert model.num_timesteps == 64

    class StopAtOnce(BaseCallback):
        def _on_step(self) -> bool:
            return False

    model.learn(1000, callback=StopAtOnce())
    assert model.num_timesteps == model.env.num_envs


@pytest.mark.parametrize("algo", ALGOS)
def test_box_actions_dict_observations_and_every_option(algo: type[MAML]) -> None:
    model = algo(
        "MultiInputPolicy",
        lambda: PointNavigationEnv(horizon=5, dict_observation=True),
        baseline="critic",
        inner_algo="ppo",
        inner_steps=2,
        first_order=True,
        learn_inner_lr=True,
        inner_max_grad_norm=0.5,
        normalize_advantage=False,
        gae_lambda=0.9,
        seed=0,
        **tiny(algo),
    )
    value_before = model.policy.value_net.weight.detach().clone()
    lrs_before = model.inner_lrs.detach().clone()  # type: ignore[union-attr]
    model.learn(64)
    assert not th.equal(value_before, model.policy.value_net.weight)  # the critic is trained
    assert not th.equal(lrs_before, model.inner_lrs)  # the step sizes are learned
    action, _ = model.predict({"position": np.zeros(2, np.float32), "time": np.zeros(1, np.float32)})
    assert action.shape == (2,)


def test_estimate_meta_gradient_is_flat_and_does_not_step() -> None:
    model = EMAML("MlpPolicy", bandit, baseline="none", seed=0, **tiny(EMAML))
    before = [p.detach().clone() for p in model.policy.parameters()]
    grad = model.estimate_meta_gradient()
    assert grad.shape == (sum(p.numel() for p in model.policy.parameters()),)
    assert all(th.equal(a, b) for a, b in zip(before, model.policy.parameters(), strict=True))
    value_slice = [(name, p.numel()) for name, p in model.policy.named_parameters()]
    offset = 0
    for name, size in value_slice:
        if name.startswith(("value_net", "mlp_extractor.value_net")):
            assert th.all(grad[offset : offset + size] == 0)
        offset += size
    assert grad.abs().sum() > 0


def test_learn_steps_along_the_estimator() -> None:
    """The first Adam step from a fresh optimizer is lr · g / (|g| + eps): its sign is the estimate's."""
    kwargs = {**TINY, "meta_steps": 1, "meta_algo": "vpg", "max_grad_norm": None, "baseline": "none"}
    estimating = EMAML("MlpPolicy", bandit, seed=4, **kwargs)
    grad = estimating.estimate_meta_gradient()
    learning = EMAML("MlpPolicy", bandit, seed=4, **kwargs)
    before = th.cat([p.detach().reshape(-1).clone() for p in learning.policy.parameters()])
    learning.learn(1)
    step = th.cat([p.detach().reshape(-1) for p in learning.policy.parameters()]) - before
    eps = learning.policy.optimizer.defaults["eps"]
    assert th.allclose(step, 1e-3 * grad / (grad.abs() + eps), atol=1e-6)


@pytest.mark.parametrize("algo", ALGOS)
def test_same_seed_same_training(algo: type[MAML]) -> None:
    params = []
    for _ in range(2):
        model = algo("MlpPolicy", lambda: PointNavigationEnv(horizon=4), seed=7, **tiny(algo))
        model.learn(64)
        params.append(th.cat([p.detach().reshape(-1) for p in model.policy.parameters()]))
    assert th.equal(params[0], params[1])
    other = algo("MlpPolicy", lambda: PointNavigationEnv(horizon=4), seed=8, **tiny(algo))
    other.learn(64)
    assert not th.equal(params[0], th.cat([p.detach().reshape(-1) for p in other.policy.parameters()]))


@pytest.mark.parametrize("algo", ALGOS)
def test_save_load_round_trip(algo: type[MAML], tmp_path: Any) -> None:
    model = algo("MlpPolicy", bandit, learn_inner_lr=True, seed=0, **tiny(algo))
    model.learn(64)
    path = tmp_path / "model.zip"
    model.save(path)
    loaded = algo.load(path, env=bandit)
    assert loaded.n_tasks == 2 and loaded.learn_inner_lr
    assert th.equal(loaded.inner_lrs, model.inner_lrs)  # type: ignore[arg-type]
    assert not th.allclose(loaded.inner_lrs, th.full_like(loaded.inner_lrs, 0.5))  # type: ignore[arg-type]
    obs = np.ones((5, 1), dtype=np.float32)
    assert np.array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    task = model.held_out_tasks()[0]
    adapted, adapted_loaded = model.adapt(task, seed=3), loaded.adapt(task, seed=3)
    for a, b in zip(adapted.parameters(), adapted_loaded.parameters(), strict=True):
        assert th.equal(a, b)
    assert np.array_equal(
        adapted.predict(obs, deterministic=True)[0], adapted_loaded.predict(obs, deterministic=True)[0]
    )
    loaded.learn(32, reset_num_timesteps=False)
    assert loaded.num_timesteps == model.num_timesteps + 32
    without_env = algo.load(path)
    assert np.array_equal(without_env.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def test_adapt_moves_the_policy_towards_the_task() -> None:
    model = MAML("MlpPolicy", bandit, inner_lr=1.0, seed=0, **{**TINY, "n_steps_per_task": 32, "envs_per_task": 8})
    obs = np.ones((1, 1), dtype=np.float32)
    for task in model.env.get_attr("tasks", indices=[0])[0]:
        adapted = model.adapt(task, seed=0)
        probs = adapted.get_distribution(th.as_tensor(obs)).distribution.probs[0]
        best = int(np.argmax(task.arm_rewards))
        assert probs[best] > 0.6  # from 0.5: one VPG step on 32 pulls of this task


def test_evaluate_meta_policy_keeps_the_order_of_the_tasks() -> None:
    from sb3_meta.common.envs.maml_tasks import BanditTask

    values = [1.0, 0.0, 0.5, 0.25, 0.75]
    tasks = [BanditTask((v, v)) for v in values]
    for env in (bandit, TwoArmedBanditVecEnv(4)):  # rebuilt at the right size / the training env in chunks
        model = MAML("MlpPolicy", env, seed=0, **TINY)
        report = evaluate_meta_policy(model, tasks)
        assert report.pre_update_returns is not None and report.post_update_returns is not None
        assert np.allclose(report.pre_update_returns, values)
        assert np.allclose(report.post_update_returns, values)
        assert report.heuristics == {}


def test_eval_callback_logs_held_out_returns() -> None:
    model = EMAML("MlpPolicy", bandit, seed=0, **{**tiny(EMAML), "eval_freq": 32, "n_eval_tasks": 3})
    logger, writer = memory_logger()
    model.set_logger(logger)
    model.learn(64)
    logged = [dump for dump in writer.dumps if "eval/pre_update_return" in dump]
    assert logged and "eval/post_update_return" in logged[-1]
    assert len(model.held_out_tasks()) == 3
    assert model.held_out_tasks() == model.held_out_tasks()  # drawn once


def test_tensorboard_logging(tmp_path: Any) -> None:
    pytest.importorskip("tensorboard")
    model = EMAML("MlpPolicy", bandit, tensorboard_log=str(tmp_path), seed=0, **tiny(EMAML))
    model.learn(32)
    assert list(tmp_path.glob("EMAML_1/events.out.tfevents.*"))
