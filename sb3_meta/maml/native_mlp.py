"""A compiled sampling step for the MAML family's MLP policies: the actor's (and the critic's) layers for every
sub-env, each task's rows under that task's parameters, without autograd.

At E-MAML's 32 tasks x one sub-env each, the step's batched matrix products (``baddbmm`` on ``[32, 1, in]``)
and ``torch.tanh`` (3.5x ``sigmoid``'s cost on this project's CPU) are mostly fixed costs per call; the kernel
(``policy_mlp.cpp``, built on first use by :mod:`sb3_meta.common.native`) runs each row through the chain in one
call, adding only the weight rows of its non-zero inputs (Krazy World's observations are one-hot). A
:class:`PolicyPlan` holds the transposed weights of one batch (:class:`~sb3_meta.maml.sampling.TaskSampler`
builds one per batch, the parameters being fixed while it samples). It applies to the policies of the
batched-matmul path (``PolicyOutputs.mlp_layers``: SB3's ``MlpPolicy`` with a parameter-free features extractor,
``Tanh``, ``ReLU`` or ``Identity`` activations) with flat float32 observations on CPU; others, and every
computation with autograd, keep torch's operations. Its ``tanh`` rounds differently from torch's: tested,
outputs equal torch's to 1e-5 (``tests/sb3_meta/test_maml_native_mlp.py``).
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import preprocess_obs
from torch import nn

from sb3_meta.common.functional import Layer, Parameters, PolicyOutputs
from sb3_meta.common.native import Kernel, address, fold_activations


def _declare(library: ctypes.CDLL) -> None:
    library.policy_mlp_forward.argtypes = [ctypes.c_int] * 3 + [ctypes.c_void_p] * 8
    library.policy_mlp_forward.restype = None


KERNEL = Kernel(Path(__file__).with_name("policy_mlp.cpp"), _declare, "MAML samples with torch's operations")


@dataclass
class ChainPlan:
    """One chain of linear layers and activations, its weights laid out for the kernel."""

    dims: list[int]
    tensors: list[th.Tensor]  # kept alive for the pointers below
    arguments: tuple[ctypes.Array, ...]  # dims, activations, weight pointers and strides, bias pointers and strides
    addresses: tuple[int, ...] = ()  # of ``arguments``, taken once

    def __post_init__(self) -> None:
        self.addresses = tuple(map(ctypes.addressof, self.arguments))

    def run(self, x: th.Tensor, n_tasks: int) -> th.Tensor:
        """``x [n_tasks * batch, in]`` (task-major) → ``[n_tasks * batch, out]``."""
        library = KERNEL.get()
        assert library is not None
        x = x.contiguous()
        out = x.new_empty(x.shape[0], self.dims[-1])
        n_layers = len(self.dims) - 1
        library.policy_mlp_forward(n_tasks, x.shape[0] // n_tasks, n_layers, *self.addresses, address(x), address(out))
        return out


def _chain_plan(layers: list[Layer], adapted: Parameters | None, shared: Parameters) -> ChainPlan | None:
    keyed = ((None if prefix is None else (prefix, cast(nn.Linear, layer)), layer) for prefix, layer in layers)
    folded = fold_activations(keyed, allow_identity=True)
    if folded is None:
        return None
    linears = [(prefix, linear, activation) for (prefix, linear), activation in folded]
    dims, activations, tensors = [linears[0][1].in_features], [], []
    weights, weight_strides, biases, bias_strides = [], [], [], []
    for prefix, linear, activation in linears:
        dims.append(linear.out_features)
        activations.append(activation)
        weight, bias = prefix + "weight", prefix + "bias"
        if adapted is not None and weight in adapted:
            w = adapted[weight].detach().transpose(1, 2).contiguous()
            weight_strides.append(linear.in_features * linear.out_features)
        else:
            w = (linear.weight if adapted is None else shared.get(weight, linear.weight)).detach().t().contiguous()
            weight_strides.append(0)
        if adapted is not None and bias in adapted:
            b: th.Tensor | None = adapted[bias].detach().contiguous()
            bias_strides.append(linear.out_features)
        else:
            own = linear.bias if adapted is None else shared.get(bias, linear.bias)
            b = None if own is None else own.detach().contiguous()
            bias_strides.append(0)
        if any(t.dtype != th.float32 or t.device.type != "cpu" for t in [w] + ([] if b is None else [b])):
            return None
        tensors += [w] + ([] if b is None else [b])
        weights.append(address(w))
        biases.append(None if b is None else address(b))
    n = len(linears)
    arguments = (
        (ctypes.c_int * (n + 1))(*dims),
        (ctypes.c_int * n)(*activations),
        (ctypes.c_void_p * n)(*weights),
        (ctypes.c_int64 * n)(*weight_strides),
        (ctypes.c_void_p * n)(*biases),
        (ctypes.c_int64 * n)(*bias_strides),
    )
    return ChainPlan(dims, tensors, arguments)


@dataclass
class PolicyPlan:
    """The actor's chain (and the critic's) of one batch's parameters."""

    module: PolicyOutputs
    n_tasks: int
    actor: ChainPlan
    critic: ChainPlan | None
    log_std: th.Tensor | None  # [n_tasks, action_dim] (adapted) or [action_dim]

    def outputs(self, observation: th.Tensor) -> dict[str, th.Tensor]:
        """What ``PolicyOutputs`` gives for ``observation [n_tasks * batch, ...]``, each task's rows under its
        parameters, as flat ``[n_tasks * batch, ...]`` tensors."""
        module = self.module
        features = preprocess_obs(observation, module.observation_space, normalize_images=module.normalize_images)
        pi_features = module.features_extractor(features)
        out = {"action": self.actor.run(pi_features, self.n_tasks)}
        if self.log_std is not None:
            n_rows, action_dim = out["action"].shape
            if self.log_std.dim() == 2:
                per_task = self.log_std.unsqueeze(1).expand(self.n_tasks, n_rows // self.n_tasks, action_dim)
                out["log_std"] = per_task.reshape(n_rows, action_dim)
            else:
                out["log_std"] = self.log_std.expand(n_rows, action_dim)
        if self.critic is not None:
            vf_features = pi_features if module.share_features_extractor else module.vf_features_extractor(features)
            out["value"] = self.critic.run(vf_features, self.n_tasks).squeeze(-1)
        return out


def plan(module: PolicyOutputs, adapted: Parameters | None, shared: Parameters, n_tasks: int) -> PolicyPlan | None:
    """The kernel's plan for sampling ``module`` with ``adapted`` per-task parameters (``None``: the module's own
    for every task), or ``None`` where it does not apply (then sample with torch's operations)."""
    layers = module.mlp_layers
    if layers is None or isinstance(module.observation_space, spaces.Dict) or not KERNEL.enabled:
        return None
    actor = _chain_plan(layers.actor, adapted, shared)
    critic = _chain_plan(layers.critic, adapted, shared) if module.with_values else None
    if actor is None or (module.with_values and critic is None) or KERNEL.get() is None:
        return None
    log_std = None
    if module.gaussian:
        if adapted is not None and "log_std" in adapted:
            log_std = adapted["log_std"].detach()
        else:
            log_std = (module.log_std if adapted is None else shared.get("log_std", module.log_std)).detach()
    return PolicyPlan(module, n_tasks, actor, critic, log_std)
