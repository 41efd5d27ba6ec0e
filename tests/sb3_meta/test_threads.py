"""Torch threads during training: one thread for the small policies on CPU, the caller's count restored (also on
an exception), the constructor's override, and training that still works after a restore."""

from __future__ import annotations

import subprocess
import sys
from typing import Any

import pytest
import torch as th
from torch import nn

from sb3_meta import MAML, RL2
from sb3_meta.common.envs.maml_tasks import TwoArmedBanditEnv
from sb3_meta.common.threads import (
    ONE_THREAD_MAX_PARAMETERS,
    check_thread_count,
    torch_threads,
    training_thread_count,
)


class FakeThreads:
    """Stands in for torch's thread setting, so that the session's real count never changes."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, count: int) -> None:
        self.count, self.calls = count, []
        monkeypatch.setattr(th, "get_num_threads", lambda: self.count)
        monkeypatch.setattr(th, "set_num_threads", self.set)

    def set(self, count: int) -> None:
        self.calls.append(count)
        self.count = count


def test_torch_threads_restores_the_callers_count_also_on_an_exception(monkeypatch: pytest.MonkeyPatch) -> None:
    threads = FakeThreads(monkeypatch, 4)
    with torch_threads(1):
        assert th.get_num_threads() == 1
    assert threads.calls == [1, 4]
    with pytest.raises(RuntimeError, match="boom"), torch_threads(2):
        raise RuntimeError("boom")
    assert threads.count == 4 and threads.calls == [1, 4, 2, 4]
    with torch_threads(None), torch_threads(4):  # nothing to change: torch is not called at all
        pass
    assert threads.calls == [1, 4, 2, 4]


def test_thread_count_by_policy_size_device_and_override() -> None:
    small = nn.Sequential(nn.Linear(183, 64), nn.Tanh(), nn.Linear(64, 64))
    large = nn.Linear(1000, ONE_THREAD_MAX_PARAMETERS // 1000)
    assert training_thread_count(small, "cpu") == 1
    assert training_thread_count(large, "cpu") is None
    assert training_thread_count(small, "cuda") is None
    assert training_thread_count(small, "cpu", n_threads=3) == 3


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2"])
def test_bad_thread_counts_are_refused(bad: Any) -> None:
    with pytest.raises(ValueError, match="n_threads"):
        check_thread_count(bad)
    with pytest.raises(ValueError, match="n_threads"):
        MAML("MlpPolicy", TwoArmedBanditEnv, n_tasks=2, n_steps_per_task=4, envs_per_task=1, n_threads=bad)
    with pytest.raises(ValueError, match="n_threads"):
        RL2("MlpLstmPolicy", "KrazyWorld-v0", n_envs=1, n_threads=bad)


# Runs in a fresh process: the caller's count there is 3, and raising torch's count again in a process breaks
# batched LU solves for the rest of it (torch 2.13), which must not reach the rest of the test session.
SCRIPT = r"""
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from sb3_meta import EMAML, ERL2, evaluate_meta_policy
from sb3_meta.common.baselines import LinearFeatureBaseline
from sb3_meta.common.envs.maml_tasks import TwoArmedBanditEnv

class Threads(BaseCallback):
    def __init__(self, fail=False):
        super().__init__()
        self.seen, self.fail = set(), fail
    def _on_step(self):
        self.seen.add(th.get_num_threads())
        if self.fail:
            raise RuntimeError("callback failed")
        return True

th.set_num_threads(3)
tiny = dict(n_tasks=2, n_steps_per_task=8, envs_per_task=2, eval_freq=0, seed=0)
model = EMAML("MlpPolicy", TwoArmedBanditEnv, **tiny)  # linear baseline: a batched solve every iteration
inside = Threads()
model.learn(64, callback=inside)
print("emaml", sorted(inside.seen), th.get_num_threads())
try:
    model.learn(64, callback=Threads(fail=True))
except RuntimeError:
    print("after exception", th.get_num_threads())
model.learn(64, callback=Threads())  # training again after counts 3 -> 1 -> 3 -> 1 -> 3
report = evaluate_meta_policy(model, model.held_out_tasks()[:2])
print("emaml again", th.get_num_threads(), bool((report.post_update_returns >= 0).all()))
weights = LinearFeatureBaseline().fit(th.randn(32, 300, 187), th.randn(32, 300))
print("fit after restore", bool(th.isfinite(weights).all() and weights.abs().sum() > 0))
override = EMAML("MlpPolicy", TwoArmedBanditEnv, n_threads=2, **tiny)
inside = Threads()
override.learn(64, callback=inside)
print("override", sorted(inside.seen), th.get_num_threads())
rl2 = ERL2("MlpLstmPolicy", "KrazyWorld-v0", n_envs=2, n_steps=8, batch_size=16, n_epochs=1, eval_freq=0,
           policy_kwargs=dict(lstm_hidden_size=8, net_arch=[8]), seed=0)
inside = Threads()
rl2.learn(16, callback=inside)
print("erl2", sorted(inside.seen), th.get_num_threads())
"""


def test_learn_uses_one_thread_and_restores_the_callers_count() -> None:
    result = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    lines = result.stdout.splitlines()
    assert "emaml [1] 3" in lines  # one thread inside learn(), the caller's 3 afterwards
    assert "after exception 3" in lines
    assert "emaml again 3 True" in lines
    assert "fit after restore True" in lines
    assert "override [2] 3" in lines
    assert "erl2 [1] 3" in lines


@pytest.mark.parametrize("n_threads, expected", [(None, 1), (2, 2)])
def test_building_the_networks_runs_with_one_thread_unless_overridden(
    monkeypatch: pytest.MonkeyPatch, n_threads: int | None, expected: int
) -> None:
    """The weight initialisation's QR decompositions ran about 1000x slower with 2 threads on a busy machine: the
    constructor and ``load`` build the networks with one thread (or ``n_threads``), then restore the caller's."""
    threads = FakeThreads(monkeypatch, 4)
    seen: list[int] = []
    orthogonal = nn.init.orthogonal_

    def recording(tensor: th.Tensor, *args: Any, **kwargs: Any) -> th.Tensor:
        seen.append(th.get_num_threads())
        return orthogonal(tensor, *args, **kwargs)

    monkeypatch.setattr(nn.init, "orthogonal_", recording)
    MAML("MlpPolicy", TwoArmedBanditEnv, n_tasks=2, n_steps_per_task=4, envs_per_task=1, n_threads=n_threads)
    kwargs = {"n_envs": 1, "n_steps": 8, "batch_size": 8, "policy_kwargs": {"lstm_hidden_size": 8}}
    RL2("MlpLstmPolicy", "KrazyWorld-v0", n_threads=n_threads, **kwargs)
    assert len(seen) >= 8 and set(seen) == {expected}  # both families' layers, every one under the setting
    assert threads.count == 4 and threads.calls[-1] == 4
