"""The differentiable, task-batched pieces of MAML: policy outputs under substituted parameters, action
distributions as plain functions and the inner SGD step (E-MAML's term is in :mod:`sb3_meta.maml.exploration`).

Per-task parameters are dicts ``{name: tensor[n_tasks, *shape]}`` over the parameters the inner update moves
(:func:`adapted_parameter_names`); the others are shared. :func:`task_batched_outputs` runs the policy of every
task at once: an MLP policy (parameter-free features extractor, ``Linear`` layers and parameter-free activations)
as batched matrix products over per-task weights, any other policy with ``torch.func.vmap`` over
``functional_call``. Per-task inner gradients come from one
``autograd.grad`` of the *sum* of the per-task losses with respect to the stacked parameters: task ``i``'s loss
depends only on slice ``i``, so slice ``i`` of that gradient is task ``i``'s own gradient.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import MlpExtractor
from torch import nn
from torch.func import functional_call, vmap

Observation = th.Tensor | dict[str, th.Tensor]
Parameters = dict[str, th.Tensor]

#: Parameter-name prefixes of the critic only; the policy-gradient inner loss never moves them.
CRITIC_PREFIXES = ("value_net.", "mlp_extractor.value_net.", "vf_features_extractor.")


def adapted_parameter_names(policy: ActorCriticPolicy) -> list[str]:
    """Names (as in ``policy.named_parameters()``) of the parameters that the inner update moves: every actor
    parameter, the critic's are shared.

    With ``Box`` actions the policy is SB3's diagonal Gaussian: the network gives the mean, and the log-std is
    one state-independent parameter vector ``log_std`` (initialised at ``policy_kwargs["log_std_init"]``, 0 by
    default, so σ = 1). The inner step adapts it like the mean's weights: ``log_std`` is in this list. That is
    the choice of MAML's and ProMP's reference code and of pytorch-maml-rl, whose published numbers the
    benchmarks are compared with, and the one the task needs: the pre-update policy must keep enough noise to
    explore, the adapted one may shrink it once the batch has shown where the reward is. The exact-gradient
    test with a Gaussian policy (``tests/sb3_meta/test_exact_gradient_gaussian.py``) checks this, and tells it
    apart from an inner step that leaves the log-std alone.
    """
    # ``features_extractor`` is ``pi_features_extractor`` (tied), so the actor's extractor is listed once.
    return [name for name, _ in policy.named_parameters() if not name.startswith(CRITIC_PREFIXES)]


class PolicyOutputs(nn.Module):
    """``forward(raw observation)`` → the action distribution's inputs (and the value) of an SB3 policy.

    ``functional_call`` only runs ``forward``; this module exposes what the meta-gradient needs from an
    :class:`~stable_baselines3.common.policies.ActorCriticPolicy` without sampling. Outputs: ``"action"``
    (logits, or the Gaussian mean), ``"log_std"`` (Gaussian only, broadcast to the mean) and, when
    ``with_values``, ``"value"``. It registers the policy's own submodules once each, under the names of
    ``policy.named_parameters()`` (the policy registers its shared features extractor under three names, which
    ``functional_call`` cannot restore safely under ``vmap``).
    """

    def __init__(self, policy: ActorCriticPolicy, with_values: bool) -> None:
        super().__init__()
        self.observation_space = policy.observation_space
        self.normalize_images = policy.normalize_images
        self.with_values = with_values
        self.share_features_extractor = policy.share_features_extractor
        self.features_extractor = policy.features_extractor  # the actor's (pi_features_extractor)
        if not policy.share_features_extractor:
            self.vf_features_extractor = policy.vf_features_extractor
        self.mlp_extractor = policy.mlp_extractor
        self.action_net = policy.action_net
        self.value_net = policy.value_net
        self.gaussian = isinstance(policy.action_space, spaces.Box)
        if self.gaussian:
            self.log_std = policy.log_std
        # The layers of the batched-matmul path of task_batched_outputs, or None: the policy takes the vmap path.
        self.mlp_layers = _mlp_layers(self)

    def forward(self, observation: Observation) -> dict[str, th.Tensor]:
        features = preprocess_obs(observation, self.observation_space, normalize_images=self.normalize_images)
        pi_features = self.features_extractor(features)
        out = {"action": self.action_net(self.mlp_extractor.forward_actor(pi_features))}
        if self.gaussian:
            out["log_std"] = self.log_std.expand_as(out["action"])
        if self.with_values:
            vf_features = pi_features if self.share_features_extractor else self.vf_features_extractor(features)
            out["value"] = self.value_net(self.mlp_extractor.forward_critic(vf_features)).squeeze(-1)
        return out


def task_batched_outputs(
    module: PolicyOutputs,
    adapted: Parameters,
    shared: Parameters,
    observation: Observation,
    unique: UniqueRows | None = None,
) -> dict[str, th.Tensor]:
    """Policy outputs of every task under its own parameters.

    :param adapted: ``{name: [n_tasks, *shape]}``, the parameters the inner update moves
    :param shared: ``{name: tensor}``, the others, the same for every task
    :param observation: ``[n_tasks, batch, *obs_shape]`` (or a dict of such tensors)
    :param unique: ``observation`` without its per-task duplicates (:func:`unique_rows`): the policy runs on the
        distinct rows only and the outputs are spread back, the same values and gradients
    :return: outputs ``[n_tasks, batch, ...]``
    """
    if unique is not None:
        outputs = task_batched_outputs(module, adapted, shared, unique.observations)
        return {key: unique.spread(value) for key, value in outputs.items()}
    if module.mlp_layers is not None:
        return _batched_mlp_outputs(module, module.mlp_layers, adapted, shared, observation)
    return vmapped_outputs(module, adapted, shared, observation)


#: :func:`unique_rows` gives up (returns ``None``) when the distinct rows are more than this fraction of a batch
UNIQUE_ROWS_MAX_FRACTION = 0.75
#: and it skips observations of more entries than this (images: the comparison would cost more than it saves)
UNIQUE_ROWS_MAX_ENTRIES = 1024


@dataclass(frozen=True)
class UniqueRows:
    """A ``[n_tasks, batch, *obs_shape]`` observation tensor without its duplicate rows inside each task.

    ``observations`` ``[n_tasks, n_unique, *obs_shape]`` holds each task's distinct rows (padded to the largest
    count with rows that no entry refers to); ``inverse`` ``[n_tasks * batch]`` is, for every entry of the batch
    in order, its row in ``observations`` flattened to ``[n_tasks * n_unique, ...]``. A policy is a function of
    the observation row by row, so running it on the distinct rows and spreading the outputs back
    (:meth:`spread`) gives the batch's outputs, and gradients through them are the same sums (the spread's
    backward adds up the duplicates' contributions). In grid worlds a batch of 500 steps holds ~180-290
    distinct observations per task: the batched forward and backward passes of the meta-objective shrink by as
    much.
    """

    observations: th.Tensor
    inverse: th.Tensor
    n_tasks: int
    batch: int

    def spread(self, values: th.Tensor) -> th.Tensor:
        """Per-row values ``[n_tasks, n_unique, ...]`` → ``[n_tasks, batch, ...]``, one for every entry."""
        flat = values.reshape(-1, *values.shape[2:]).index_select(0, self.inverse)
        return flat.reshape(self.n_tasks, self.batch, *values.shape[2:])


_PROJECTIONS: dict[tuple[int, str], th.Tensor] = {}


def _projection(size: int, device: th.device) -> th.Tensor:
    """Two fixed random float32 directions ``[2, size]``: row keys for sorting (any directions work: rows are
    compared with their group's representative afterwards)."""
    key = (size, str(device))
    if key not in _PROJECTIONS:
        generator = th.Generator().manual_seed(size)
        _PROJECTIONS[key] = th.randn(2, size, generator=generator).to(device)
    return _PROJECTIONS[key]


def _row_keys(flat: th.Tensor) -> th.Tensor:
    """``[n_tasks, batch, d]`` → ``[n_tasks, batch]`` int64 keys: the bits of two float32 projections side by
    side, equal for equal rows (two different rows share a key with probability ~1e-14)."""
    projected = nn.functional.linear(flat.float(), _projection(flat.shape[-1], flat.device)).contiguous()
    bits = projected.view(th.int32).to(th.int64)
    return (bits[..., 0] << 32) | (bits[..., 1] & 0xFFFFFFFF)


def unique_rows(observation: Observation) -> UniqueRows | None:
    """The distinct rows of every task's batch ``[n_tasks, batch, *obs_shape]``, or ``None`` where that does not
    pay: a dict observation, rows of more than :data:`UNIQUE_ROWS_MAX_ENTRIES` entries, or more than
    :data:`UNIQUE_ROWS_MAX_FRACTION` of the rows distinct.

    Rows are grouped by sorting a random projection of them, and every row is then compared with its group's
    representative: if two different rows ever share a key, this returns ``None`` and the caller runs on the
    full batch, so the grouping is exact.
    """
    if isinstance(observation, dict) or observation.dim() < 3:
        return None
    n_tasks, batch = observation.shape[:2]
    flat = observation.reshape(n_tasks, batch, -1)
    if batch < 2 or flat.shape[-1] > UNIQUE_ROWS_MAX_ENTRIES:
        return None
    sorted_keys, order = th.sort(_row_keys(flat), dim=1)
    first_of_group = th.ones_like(order, dtype=th.bool)
    first_of_group[:, 1:] = sorted_keys[:, 1:] != sorted_keys[:, :-1]
    group = th.cumsum(first_of_group, dim=1) - 1  # of each entry, in sorted order
    n_unique = int(group[:, -1].max()) + 1
    if n_unique > UNIQUE_ROWS_MAX_FRACTION * batch:
        return None
    inverse = th.empty_like(group).scatter_(1, order, group)
    # a representative entry of each group (slots past a task's own count keep its entry 0)
    representative = th.zeros(n_tasks, n_unique, dtype=order.dtype, device=order.device).scatter_(1, group, order)
    offsets = th.arange(n_tasks, device=order.device).unsqueeze(1)
    rows = observation.reshape(n_tasks * batch, *observation.shape[2:])
    unique = rows.index_select(0, (representative + offsets * batch).reshape(-1))
    flat_inverse = (inverse + offsets * n_unique).reshape(-1)
    if not th.equal(unique.index_select(0, flat_inverse), rows):  # two different rows shared a key
        return None
    return UniqueRows(unique.reshape(n_tasks, n_unique, *observation.shape[2:]), flat_inverse, n_tasks, batch)


def vmapped_outputs(
    module: PolicyOutputs, adapted: Parameters, shared: Parameters, observation: Observation
) -> dict[str, th.Tensor]:
    """:func:`task_batched_outputs` for any policy: ``vmap`` over ``functional_call``, one task per slice."""

    def one_task(task_params: Parameters, task_obs: Observation) -> dict[str, th.Tensor]:
        return functional_call(module, (task_params, shared), (task_obs,))

    return vmap(one_task)(adapted, observation)


# A layer of an MLP chain: the parameter-name prefix of an ``nn.Linear`` (``prefix + "weight"``), or ``None`` for
# a module without parameters (an activation).
Layer = tuple[str | None, nn.Module]


def _chain(module: nn.Module, prefix: str) -> list[Layer] | None:
    """``module`` as the layers it runs in order, if it is a ``Linear`` or a ``Sequential`` of them and of
    parameter-free modules; ``None`` otherwise."""
    if isinstance(module, nn.Linear):
        return [(prefix, module)]
    if isinstance(module, nn.Sequential):
        layers: list[Layer] = []
        for name, child in module.named_children():
            sub = _chain(child, f"{prefix}{name}.")
            if sub is None:
                return None
            layers += sub
        return layers
    if next(module.parameters(), None) is None:
        return [(None, module)]
    return None


@dataclass(frozen=True)
class MLPLayers:
    """The actor's and the critic's layers after a parameter-free features extractor (SB3's ``MlpPolicy``)."""

    actor: list[Layer]
    critic: list[Layer]


def plain_mlp_extractor(mlp: nn.Module) -> bool:
    """Whether ``mlp`` is SB3's ``MlpExtractor``, or a subclass that runs its ``policy_net`` and ``value_net`` as
    it does (the fast paths run those networks' layers themselves)."""
    if not isinstance(mlp, MlpExtractor):
        return False
    kind = type(mlp)
    return kind.forward_actor is MlpExtractor.forward_actor and kind.forward_critic is MlpExtractor.forward_critic


def _mlp_layers(module: PolicyOutputs) -> MLPLayers | None:
    extractors = [module.features_extractor]
    if not module.share_features_extractor:
        extractors.append(module.vf_features_extractor)
    if any(next(extractor.parameters(), None) is not None for extractor in extractors):
        return None
    mlp = module.mlp_extractor
    if not plain_mlp_extractor(mlp):
        return None
    actor = _chain(mlp.policy_net, "mlp_extractor.policy_net.")
    critic = _chain(mlp.value_net, "mlp_extractor.value_net.")
    action = _chain(module.action_net, "action_net.")
    value = _chain(module.value_net, "value_net.")
    if actor is None or critic is None or action is None or value is None:
        return None
    return MLPLayers(actor=actor + action, critic=critic + value)


def _run_layers(layers: list[Layer], x: th.Tensor, adapted: Parameters, shared: Parameters) -> th.Tensor:
    """``x`` ``[n_tasks, batch, d]`` through the layers, per-task weights ``[n_tasks, out, in]`` by batched matmul."""
    n_tasks, batch = x.shape[:2]
    for prefix, layer in layers:
        if prefix is None:  # parameter-free: run on the flat batch, so any module taking [N, d] works
            x = layer(x.reshape(n_tasks * batch, -1)).reshape(n_tasks, batch, -1)
            continue
        linear = cast(nn.Linear, layer)
        weight, bias = prefix + "weight", prefix + "bias"
        if weight in adapted and bias in adapted:
            x = th.baddbmm(adapted[bias].unsqueeze(1), x, adapted[weight].transpose(1, 2))
        elif weight not in adapted and bias not in adapted:  # shared by every task (the critic): one linear map
            shared_bias = None if linear.bias is None else shared.get(bias, linear.bias)
            x = nn.functional.linear(x, shared.get(weight, linear.weight), shared_bias)
        else:
            if weight in adapted:
                x = th.bmm(x, adapted[weight].transpose(1, 2))
            else:
                x = nn.functional.linear(x, shared.get(weight, linear.weight))
            if bias in adapted:
                x = x + adapted[bias].unsqueeze(1)
            elif linear.bias is not None:
                x = x + shared.get(bias, linear.bias)
    return x


def _batched_mlp_outputs(
    module: PolicyOutputs, layers: MLPLayers, adapted: Parameters, shared: Parameters, observation: Observation
) -> dict[str, th.Tensor]:
    """:meth:`PolicyOutputs.forward` of every task under its own parameters, without ``vmap``."""
    first = next(iter(observation.values())) if isinstance(observation, dict) else observation
    n_tasks, batch = first.shape[:2]
    if isinstance(observation, dict):
        flat: Observation = {
            key: value.reshape(n_tasks * batch, *value.shape[2:]) for key, value in observation.items()
        }
    else:
        flat = observation.reshape(n_tasks * batch, *observation.shape[2:])
    features = preprocess_obs(flat, module.observation_space, normalize_images=module.normalize_images)
    pi_features = module.features_extractor(features)
    out = {"action": _run_layers(layers.actor, pi_features.reshape(n_tasks, batch, -1), adapted, shared)}
    if module.gaussian:
        log_std = adapted["log_std"].unsqueeze(1) if "log_std" in adapted else shared.get("log_std", module.log_std)
        out["log_std"] = log_std.expand_as(out["action"])
    if module.with_values:
        vf_features = pi_features if module.share_features_extractor else module.vf_features_extractor(features)
        value = _run_layers(layers.critic, vf_features.reshape(n_tasks, batch, -1), adapted, shared)
        out["value"] = value.squeeze(-1)
    return out


def shared_outputs(module: PolicyOutputs, observation: Observation) -> dict[str, th.Tensor]:
    """``module(observation)`` for a batch under the module's own parameters (``[batch, *obs_shape]``): an MLP
    policy runs its layers' own operations (``nn.functional.linear`` on each ``Linear``'s tensors, the activation
    modules as they are) without the module calls around them, so the values are the same; any other policy
    runs ``module(observation)``."""
    layers = module.mlp_layers
    if layers is None:
        return module(observation)
    features = preprocess_obs(observation, module.observation_space, normalize_images=module.normalize_images)
    pi_features = module.features_extractor(features)
    out = {"action": _run_own_layers(layers.actor, pi_features)}
    if module.gaussian:
        out["log_std"] = module.log_std.expand_as(out["action"])
    if module.with_values:
        vf_features = pi_features if module.share_features_extractor else module.vf_features_extractor(features)
        out["value"] = _run_own_layers(layers.critic, vf_features).squeeze(-1)
    return out


def _run_own_layers(layers: list[Layer], x: th.Tensor) -> th.Tensor:
    for prefix, layer in layers:
        if prefix is None:
            x = layer(x)
        else:
            linear = cast(nn.Linear, layer)
            x = nn.functional.linear(x, linear.weight, linear.bias)
    return x


def stack_for_tasks(params: Parameters, n_tasks: int) -> Parameters:
    """The same parameters for every task, ``[n_tasks, *shape]``, still a differentiable function of them."""
    return {name: tensor.unsqueeze(0).expand(n_tasks, *tensor.shape) for name, tensor in params.items()}


def multinomial_one(probs: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
    """``th.multinomial(probs, 1, generator=generator)`` for probabilities ``[n, k]`` (rows that sum to 1), by
    its own algorithm (ATen's one-sample path: q ~ Exp(1), the argmax of probs / q) without its validity checks,
    which cost as much as the draw: the same picks ``[n, 1]``, the same generator state after (tested)."""
    return (probs / th.empty_like(probs).exponential_(1, generator=generator)).argmax(-1, keepdim=True)


class ActionDistribution:
    """Log-probability (summed over action dimensions), entropy and sampling as plain functions of the outputs
    of :class:`PolicyOutputs`, for ``Discrete``, ``MultiDiscrete``, ``MultiBinary`` and ``Box`` actions.

    SB3's distribution objects keep state and assume a 2-D batch; these work on any leading shape and take an
    explicit ``torch.Generator``.
    """

    def __init__(self, action_space: spaces.Space) -> None:
        self.action_space = action_space
        if isinstance(action_space, spaces.Discrete):
            self.kind, self.nvec = "categorical", [int(action_space.n)]
        elif isinstance(action_space, spaces.MultiDiscrete):
            self.kind, self.nvec = "categorical", [int(n) for n in action_space.nvec.ravel()]
        elif isinstance(action_space, spaces.MultiBinary):
            self.kind, self.nvec = "bernoulli", []
        elif isinstance(action_space, spaces.Box):
            self.kind, self.nvec = "gaussian", []
        else:
            raise ValueError(
                f"Unsupported action space {action_space}: use Discrete, MultiDiscrete, MultiBinary or Box"
            )

    def _log_softmax_parts(self, logits: th.Tensor) -> list[th.Tensor]:
        return [th.log_softmax(part, dim=-1) for part in th.split(logits, self.nvec, dim=-1)]

    def log_prob(self, outputs: dict[str, th.Tensor], actions: th.Tensor) -> th.Tensor:
        logits = outputs["action"]
        if self.kind == "categorical":
            if isinstance(self.action_space, spaces.Discrete):
                actions = actions.unsqueeze(-1)
            parts = self._log_softmax_parts(logits)
            index = actions.long()
            return sum(part.gather(-1, index[..., j : j + 1]).squeeze(-1) for j, part in enumerate(parts))  # type: ignore[return-value]
        if self.kind == "bernoulli":
            log_p = -nn.functional.binary_cross_entropy_with_logits(logits, actions.float(), reduction="none")
            return log_p.sum(-1)
        log_std = outputs["log_std"]
        z = (actions - logits) * th.exp(-log_std)
        return (-0.5 * z.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)

    def entropy(self, outputs: dict[str, th.Tensor]) -> th.Tensor:
        logits = outputs["action"]
        if self.kind == "categorical":
            return sum(-(part.exp() * part).sum(-1) for part in self._log_softmax_parts(logits))  # type: ignore[return-value]
        if self.kind == "bernoulli":
            p = th.sigmoid(logits)
            return nn.functional.binary_cross_entropy_with_logits(logits, p, reduction="none").sum(-1)
        return (outputs["log_std"] + 0.5 * (1.0 + math.log(2 * math.pi))).sum(-1)

    def sample(
        self, outputs: dict[str, th.Tensor], generator: th.Generator | None, deterministic: bool = False
    ) -> th.Tensor:
        logits = outputs["action"]
        if self.kind == "categorical":
            picks = []
            for part in th.split(logits, self.nvec, dim=-1):
                if deterministic:
                    picks.append(part.argmax(-1))
                else:
                    flat = th.softmax(part.reshape(-1, part.shape[-1]), dim=-1)
                    picks.append(th.multinomial(flat, 1, generator=generator).reshape(part.shape[:-1]))
            return picks[0] if isinstance(self.action_space, spaces.Discrete) else th.stack(picks, dim=-1)
        if self.kind == "bernoulli":
            p = th.sigmoid(logits)
            if deterministic:
                return (p > 0.5).float()
            return (th.rand(p.shape, generator=generator, device=p.device) < p).float()
        if deterministic:
            return logits
        noise = th.randn(logits.shape, generator=generator, device=logits.device)
        return logits + noise * outputs["log_std"].exp()

    def sample_with_log_prob(
        self, outputs: dict[str, th.Tensor], generator: th.Generator | None, deterministic: bool = False
    ) -> tuple[th.Tensor, th.Tensor]:
        """:meth:`sample` and :meth:`log_prob` of what it drew: the same draws and values, fewer operations for
        ``Discrete`` actions (the sampling loop's case)."""
        if not isinstance(self.action_space, spaces.Discrete):
            actions = self.sample(outputs, generator, deterministic)
            return actions, self.log_prob(outputs, actions)
        logits = outputs["action"]
        flat = logits.reshape(-1, logits.shape[-1])
        picks = flat.argmax(-1, keepdim=True) if deterministic else multinomial_one(th.softmax(flat, dim=-1), generator)
        log_prob = th.log_softmax(flat, dim=-1).gather(-1, picks)
        return picks.reshape(logits.shape[:-1]), log_prob.reshape(logits.shape[:-1])


def inner_sgd_step(
    params: Parameters,
    task_losses: th.Tensor,
    inner_lrs: th.Tensor | Sequence[th.Tensor] | float,
    max_grad_norm: float | None,
    first_order: bool,
) -> tuple[Parameters, th.Tensor]:
    """One differentiable SGD step per task: θ_{k+1} = θ_k − α ⊙ clip(∇ L_task(θ_k)).

    :param params: per-task parameters ``[n_tasks, *shape]`` (part of the autograd graph of θ)
    :param task_losses: ``[n_tasks]``, task ``i``'s loss depends on slice ``i`` of ``params`` only
    :param inner_lrs: one step size for all, one per parameter tensor (a tensor ``[n_params]``), or one per
        scalar parameter (a sequence of tensors shaped like the parameters, Meta-SGD)
    :param max_grad_norm: per-task clipping of the whole gradient's norm; ``None``: off
    :param first_order: drop the dependence of the gradient on θ (first-order MAML)
    :return: the new per-task parameters and the per-task gradient norms (detached)
    """
    names = list(params)
    grads = th.autograd.grad(
        task_losses.sum(),
        [params[name] for name in names],
        create_graph=not first_order,
        retain_graph=True,  # the forward's graph still feeds the E-MAML term and the value loss
        allow_unused=True,
        materialize_grads=True,
    )
    if first_order:
        grads = tuple(g.detach() for g in grads)
    n_tasks = task_losses.shape[0]
    squares = sum(g.reshape(n_tasks, -1).pow(2).sum(1) for g in grads)
    # the floor keeps sqrt's derivative finite at a zero gradient (else NaN weights under clipping)
    norms = th.sqrt(squares.clamp_min(1e-30))  # type: ignore[union-attr]
    if max_grad_norm is not None:
        scale = th.clamp(max_grad_norm / (norms + 1e-6), max=1.0)
        grads = tuple(g * scale.reshape(n_tasks, *([1] * (g.dim() - 1))) for g in grads)
    updated = {}
    for j, (name, grad) in enumerate(zip(names, grads, strict=True)):
        lr = inner_lrs if isinstance(inner_lrs, float | int) else inner_lrs[j]
        updated[name] = params[name] - lr * grad
    return updated, norms.detach()
