"""The MAML family's compiled sampling step (sb3_meta/maml/policy_mlp.cpp) against torch's batched path."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch as th
from gymnasium import spaces

from sb3_meta import EMAML
from sb3_meta.common.functional import (
    PolicyOutputs,
    adapted_parameter_names,
    shared_outputs,
    stack_for_tasks,
    task_batched_outputs,
)
from sb3_meta.maml import native_mlp

from .test_maml_fast_path import ACTION_SPACES, make_policy

N_TASKS, BATCH = 3, 4
SPARSE_OBS = spaces.Box(0.0, 1.0, (40,), dtype=np.float32)


def observations(space: spaces.Space, dense: bool, generator: th.Generator) -> th.Tensor:
    n = N_TASKS * BATCH
    if isinstance(space, spaces.Discrete):
        return th.randint(0, int(space.n), (n,), generator=generator)
    if dense:
        return th.rand(n, *space.shape, generator=generator) * 2 - 1
    x = th.zeros(n, *space.shape)  # one-hot blocks, as a Krazy World observation
    x.scatter_(1, th.randint(0, int(space.shape[0]), (n, 5), generator=generator), 1.0)
    return x


def test_the_compiled_step_is_built_here() -> None:
    assert native_mlp.KERNEL.get() is not None, native_mlp.KERNEL.error


CASES = [(SPARSE_OBS, space, {}) for space in ACTION_SPACES] + [
    (SPARSE_OBS, spaces.Discrete(3), {"share_features_extractor": False}),
    (SPARSE_OBS, spaces.Discrete(3), {"net_arch": {"pi": [8, 12], "vf": [5]}, "activation_fn": th.nn.ReLU}),
    (SPARSE_OBS, spaces.Discrete(3), {"net_arch": {"pi": [], "vf": []}}),
    (spaces.Discrete(7), spaces.Discrete(3), {}),
]


@pytest.mark.parametrize(("observation_space", "action_space", "kwargs"), CASES)
@pytest.mark.parametrize("with_values", [True, False])
@pytest.mark.parametrize("dense", [False, True], ids=["sparse", "dense"])
def test_compiled_step_computes_what_torch_computes(
    observation_space: spaces.Space, action_space: spaces.Space, kwargs: dict[str, Any], with_values: bool, dense: bool
) -> None:
    policy = make_policy(observation_space, action_space, **kwargs)
    module = PolicyOutputs(policy, with_values=with_values)
    generator = th.Generator().manual_seed(3)
    obs = observations(observation_space, dense, generator)
    named = {name: p.detach() for name, p in policy.named_parameters()}
    names = adapted_parameter_names(policy)
    shared = {name: p for name, p in named.items() if name not in names}
    stacked = stack_for_tasks({name: named[name] for name in names}, N_TASKS)
    adapted = {name: p + 0.2 * th.randn(p.shape, generator=generator) for name, p in stacked.items()}
    with th.no_grad():
        for per_task in (None, adapted):
            plan = native_mlp.plan(module, per_task, shared, N_TASKS)
            assert plan is not None
            got = plan.outputs(obs)
            if per_task is None:
                want = shared_outputs(module, obs)
            else:
                grouped = obs.reshape(N_TASKS, BATCH, *obs.shape[1:])
                batched = task_batched_outputs(module, per_task, shared, grouped)
                want = {key: value.reshape(N_TASKS * BATCH, *value.shape[2:]) for key, value in batched.items()}
            assert got.keys() == want.keys()
            for key in want:
                th.testing.assert_close(got[key], want[key], rtol=1e-5, atol=1e-5, msg=key)
        # each task's rows are under that task's parameters: another task's parameters give other outputs
        plan = native_mlp.plan(module, adapted, shared, N_TASKS)
        assert plan is not None
        swapped = {name: p.flip(0) for name, p in adapted.items()}
        other = native_mlp.plan(module, swapped, shared, N_TASKS)
        assert other is not None
        assert not th.allclose(plan.outputs(obs)["action"], other.outputs(obs)["action"], atol=1e-3)


def test_policies_the_kernel_cannot_run_keep_torch() -> None:
    dict_space = spaces.Dict({"a": spaces.Box(-1, 1, (2,), dtype=np.float32)})
    policy = make_policy(dict_space, spaces.Discrete(3))
    assert native_mlp.plan(PolicyOutputs(policy, with_values=False), None, {}, N_TASKS) is None
    elu = make_policy(SPARSE_OBS, spaces.Discrete(3), activation_fn=th.nn.ELU)
    assert native_mlp.plan(PolicyOutputs(elu, with_values=False), None, {}, N_TASKS) is None
    plain = PolicyOutputs(make_policy(SPARSE_OBS, spaces.Discrete(3)), with_values=False)
    assert native_mlp.plan(plain, None, {}, N_TASKS) is not None


def test_emaml_samples_the_same_batches_with_and_without_the_kernel(monkeypatch: pytest.MonkeyPatch) -> None:
    model = EMAML("MlpPolicy", "KrazyWorld-v0", n_tasks=4, n_steps_per_task=60, eval_freq=0, seed=0)
    model.learn(4 * 60 * 2)  # one meta-iteration: θ away from its initialisation
    tasks = model.held_out_tasks()[: model.n_tasks]
    named = {name: p.detach() for name, p in model.policy.named_parameters()}
    names = adapted_parameter_names(model.policy)
    generator = th.Generator().manual_seed(2)
    stacked = stack_for_tasks({name: named[name] for name in names}, model.n_tasks)
    adapted = {name: p + 0.1 * th.randn(p.shape, generator=generator) for name, p in stacked.items()}
    shared = {name: p for name, p in named.items() if name not in names}
    for per_task in (None, adapted):
        rollouts = []
        for compiled in (True, False):
            monkeypatch.setattr(native_mlp.KERNEL, "enabled", compiled)
            model.env.seed(7)
            rollout = model._sampler.collect(model.env, tasks, per_task, shared, th.Generator().manual_seed(5))
            assert rollout is not None
            rollouts.append(rollout)
        fast, slow = rollouts
        th.testing.assert_close(fast.observations, slow.observations, rtol=0, atol=0)  # the same actions drawn,
        th.testing.assert_close(fast.actions, slow.actions, rtol=0, atol=0)  # hence the same trajectories
        th.testing.assert_close(fast.log_probs, slow.log_probs, rtol=1e-5, atol=1e-6)
