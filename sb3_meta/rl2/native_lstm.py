"""A compiled one-layer LSTM for RL²'s padding-free training pass (forward and backward), built on first use.

oneDNN's LSTM kernel, which ``nn.LSTM`` calls on CPU, spends most of RL²'s training time in the input
projection of the observations, which on Krazy World are one-hot (11 non-zeros in 189): forward, weight
gradient and an input gradient nobody needs, all dense. ``packed_lstm.cpp`` computes the same function
(to float rounding) on the packed rows of a :class:`~sb3_meta.rl2.buffers.SequenceLayout`: the projection
skips the zeros (dense inputs take one matrix product), each step runs on the sequences still alive only,
no input gradient is formed, and the matrix products call the BLAS inside torch's own library.

It is built on first use (:mod:`sb3_meta.common.native`). Without a compiler, or with ``SB3_META_NATIVE=0``
(or ``KERNEL.enabled = False``), :func:`available` is false and RL² trains with oneDNN's LSTM as before (a
warning says why, once). Tested against ``nn.LSTM``: ``tests/sb3_meta/test_rl2_native_lstm.py``.
"""

from __future__ import annotations

import ctypes
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import torch as th
from torch import nn

from sb3_meta.common.native import Kernel, address, fold_activations


def _declare(library: ctypes.CDLL) -> None:
    pointer, integer = ctypes.c_void_p, ctypes.c_int
    library.packed_lstm_forward.argtypes = [integer] * 4 + [pointer] * 15
    library.packed_lstm_backward.argtypes = [integer] * 5 + [pointer] * 11 + [integer] + [pointer] * 4
    library.packed_lstm_forward.restype = library.packed_lstm_backward.restype = None
    library.tanh_forward.argtypes = [ctypes.c_int64, pointer, pointer]
    library.policy_step.argtypes = [integer] * 3 + [pointer] * 20 + [integer] * 2
    library.tanh_forward.restype = library.policy_step.restype = None


KERNEL = Kernel(Path(__file__).with_name("packed_lstm.cpp"), _declare, "RL2 trains with oneDNN's LSTM (slower)")


def available() -> bool:
    """Whether the compiled LSTM is enabled and built (building it on the first call)."""
    return KERNEL.get() is not None


def applies(lstm: nn.LSTM, features: th.Tensor, states: tuple[th.Tensor, th.Tensor]) -> bool:
    """Whether :func:`packed_lstm` can run ``lstm`` here: one plain layer, float32 on CPU, and no gradient
    wanted for the input or the initial states (the kernel forms none)."""
    plain = lstm.num_layers == 1 and not lstm.bidirectional and lstm.proj_size == 0
    on_cpu = all(t.device.type == "cpu" and t.dtype == th.float32 for t in (features, *states, lstm.weight_ih_l0))
    no_input_grad = not (features.requires_grad or states[0].requires_grad or states[1].requires_grad)
    return plain and on_cpu and no_input_grad and available()


def _forward(
    x: th.Tensor,
    w_ih: th.Tensor,
    w_ih_t: th.Tensor,
    w_hh: th.Tensor,
    bias: th.Tensor,
    h0: th.Tensor,
    c0: th.Tensor,
    alive: th.Tensor,
    rows: th.Tensor,
) -> tuple[th.Tensor, tuple[th.Tensor, ...], bool]:
    """The kernel's forward: the outputs in row order, what the backward needs, and whether x was dense."""
    library = KERNEL.get()
    assert library is not None
    n_rows, in_dim = x.shape
    hidden = w_hh.shape[1]
    dense = ctypes.c_int(0)
    acts = x.new_empty(n_rows, 4 * hidden)
    cs, tcs, hs, out = (x.new_empty(n_rows, hidden) for _ in range(4))
    library.packed_lstm_forward(
        n_rows, in_dim, hidden, len(alive),
        *map(address, (alive, rows, x, h0, c0, w_ih, w_ih_t, w_hh, bias)),
        ctypes.byref(dense),
        *map(address, (acts, cs, tcs, hs, out)),
    )  # fmt: skip
    return out, (acts, cs, tcs, hs), bool(dense.value)


class _PackedLSTM(th.autograd.Function):
    @staticmethod
    def forward(
        ctx: Any,
        x: th.Tensor,
        w_ih: th.Tensor,
        w_hh: th.Tensor,
        bias: th.Tensor,
        h0: th.Tensor,
        c0: th.Tensor,
        alive: th.Tensor,
        rows: th.Tensor,
    ) -> th.Tensor:
        out, saved, dense = _forward(x, w_ih, w_ih.detach().t().contiguous(), w_hh, bias, h0, c0, alive, rows)
        ctx.save_for_backward(x, w_hh, h0, c0, *saved, alive, rows)
        ctx.dense = dense
        return out

    @staticmethod
    def backward(ctx: Any, grad_out: th.Tensor) -> tuple[th.Tensor | None, ...]:
        library = KERNEL.get()
        assert library is not None
        x, w_hh, h0, c0, acts, cs, tcs, hs, alive, rows = ctx.saved_tensors
        grad_out = grad_out.contiguous()
        n_rows, in_dim = x.shape
        hidden = w_hh.shape[1]
        dz = x.new_empty(n_rows, 4 * hidden)
        dw_ih, dw_hh, db = x.new_empty(4 * hidden, in_dim), th.empty_like(w_hh), x.new_empty(4 * hidden)
        library.packed_lstm_backward(
            n_rows, in_dim, hidden, len(alive), h0.shape[0],
            *map(address, (alive, rows, x, h0, c0, w_hh, acts, cs, tcs, hs, grad_out)),
            int(ctx.dense),
            *map(address, (dz, dw_ih, dw_hh, db)),
        )  # fmt: skip
        return None, dw_ih, dw_hh, db, None, None, None, None


class _Tanh(th.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x: th.Tensor) -> th.Tensor:
        y = _tanh(x)
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx: Any, grad_y: th.Tensor) -> th.Tensor:
        (y,) = ctx.saved_tensors
        return th.ops.aten.tanh_backward(grad_y, y)


def _tanh(x: th.Tensor) -> th.Tensor:
    library = KERNEL.get()
    assert library is not None
    x = x.contiguous()
    y = th.empty_like(x)
    library.tanh_forward(x.numel(), address(x), address(y))
    return y


def tanh(x: th.Tensor) -> th.Tensor:
    """``torch.tanh(x)``, by the kernel's tanh for float32 on CPU (within 5 float ulps; torch's tanh takes 3.5
    times its sigmoid on this project's CPU, 6 times the kernel's), else by torch. Its gradient is torch's
    ``tanh_backward`` of the output, as ``torch.tanh``'s is; no second derivative (RL² needs none)."""
    if x.dtype != th.float32 or x.device.type != "cpu" or not available():
        return th.tanh(x)
    return cast(th.Tensor, _Tanh.apply(x)) if x.requires_grad and th.is_grad_enabled() else _tanh(x)


def _weights(lstm: nn.LSTM) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """The LSTM's input and recurrent weights and its summed biases (zeros without biases)."""
    w_ih, w_hh = cast(th.Tensor, lstm.weight_ih_l0), cast(th.Tensor, lstm.weight_hh_l0)
    if lstm.bias:
        bias = cast(th.Tensor, lstm.bias_ih_l0) + cast(th.Tensor, lstm.bias_hh_l0)
    else:
        bias = w_hh.new_zeros(4 * lstm.hidden_size)
    return w_ih.contiguous(), w_hh.contiguous(), bias


_STEP_INDEX: dict[int, tuple[th.Tensor, th.Tensor]] = {}
_Weights = tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]
_STEP_WEIGHTS: weakref.WeakKeyDictionary[nn.LSTM, tuple[tuple[tuple[int, int], ...], _Weights]]
_STEP_WEIGHTS = weakref.WeakKeyDictionary()


def _step_weights(lstm: nn.LSTM) -> _Weights:
    """W_ih, W_ih transposed, W_hh and the summed biases, kept while the parameters are unchanged: torch's
    version counters see most in-place changes (an optimizer step, ``load_state_dict``), not one made through
    ``.data`` nor the step of a fused optimizer (``torch.optim.Adam(fused=True)`` leaves them as they are), so
    collection and evaluation also drop the kept copies when they start (:func:`forget_step_weights`)."""
    versions = tuple((p.data_ptr(), p._version) for p in lstm.parameters())
    cached = _STEP_WEIGHTS.get(lstm)
    if cached is None or cached[0] != versions:
        w_ih, w_hh, bias = _weights(lstm)
        cached = versions, (w_ih, w_ih.t().contiguous(), w_hh, bias)
        _STEP_WEIGHTS[lstm] = cached
    return cached[1]


def forget_step_weights(module: nn.Module) -> None:
    """Drop the weights :func:`lstm_step` keeps for the LSTMs in ``module``: its parameters may have changed
    without a version counter seeing it (RL²'s collection and evaluation call it first)."""
    for child in module.modules():
        if isinstance(child, nn.LSTM):
            _STEP_WEIGHTS.pop(child, None)


@th.no_grad()
def lstm_step(lstm: nn.LSTM, x: th.Tensor, states: tuple[th.Tensor, th.Tensor]) -> tuple[th.Tensor, th.Tensor]:
    """One step of ``lstm`` on ``x [batch, input_size]`` without autograd (RL²'s collection and evaluation
    steps; see :func:`applies`): the new hidden and cell states ``[batch, hidden]``.

    :param states: the hidden and cell states ``[1, batch, hidden]``
    """
    n_rows = x.shape[0]
    if n_rows not in _STEP_INDEX:
        _STEP_INDEX[n_rows] = (th.tensor([n_rows]), th.arange(n_rows))
    alive, rows = _STEP_INDEX[n_rows]
    h0, c0 = (state[0].contiguous() for state in states)
    out, (_, cs, _, _), _ = _forward(x.contiguous(), *_step_weights(lstm), h0, c0, alive, rows)
    return out, cs


def packed_lstm(
    lstm: nn.LSTM, x: th.Tensor, states: tuple[th.Tensor, th.Tensor], alive: th.Tensor, rows: th.Tensor
) -> th.Tensor:
    """``lstm``'s outputs for the rows of packed sequences, in the input's row order (see :func:`applies`).

    :param x: ``[n_rows, input_size]``, the minibatch's rows
    :param states: initial hidden and cell states of the sequences sorted by length, ``[1, n_seq, hidden]``
    :param alive: ``[n_steps]`` int64, how many sorted sequences are still running at each step
    :param rows: ``[n_rows]`` int64, the row of ``x`` of each packed position (time-major, alive prefix)
    :return: ``[n_rows, hidden]``
    """
    h0, c0 = (state[0].contiguous() for state in states)
    out: th.Tensor = _PackedLSTM.apply(x.contiguous(), *_weights(lstm), h0, c0, alive, rows)
    return out


def head_layers(modules: Sequence[nn.Module]) -> list[tuple[nn.Linear, int]] | None:
    """The ``Linear`` layers of a chain of modules (each a ``Linear`` or a ``Sequential``), each with the code of
    the activation that follows it (:func:`~sb3_meta.common.native.fold_activations`: 0 none, 1 ``Tanh``, 2
    ``ReLU``); ``None`` if the chain has other layers (``Identity`` included)."""
    layers = (layer for module in modules for layer in (module if type(module) is nn.Sequential else (module,)))
    keyed = ((cast(nn.Linear, layer) if type(layer) is nn.Linear else None, layer) for layer in layers)
    return fold_activations(keyed, allow_identity=False)


def _layers(chains: tuple[tuple[nn.Module, ...], ...]) -> tuple[nn.Module, ...]:
    """The layers of the chains, each ``Sequential`` opened (its ``_modules``: no ``__getattr__`` per layer)."""
    return tuple(
        layer
        for chain in chains
        for module in chain
        for layer in (module._modules.values() if type(module) is nn.Sequential else (module,))
    )


@dataclass
class StepPlan:
    """The heads of :func:`policy_step` as the kernel reads them: the layers' shapes, parameter addresses and
    activations, and workspace per batch size. Valid while the parameters keep their storage
    (:meth:`current`): optimizer steps and ``load_state_dict`` change values in place, which the kernel reads."""

    lstm: nn.LSTM
    layers: tuple[nn.Module, ...]
    heads: tuple[list[tuple[nn.Linear, int]], list[tuple[nn.Linear, int]]]
    critic_reads_input: bool = False
    parameters: tuple[th.Tensor, ...] = ()
    keys: tuple[int, ...] = ()
    arguments: tuple[Any, ...] = ()
    widths: tuple[int, int] = (0, 0)
    widest: int = 1
    workspace: dict[int, tuple[th.Tensor, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        layers = [pair for head in self.heads for pair in head]
        self.parameters = tuple(p for linear, _ in layers for p in (linear.weight, linear.bias) if p is not None)
        self.keys = tuple(p.data_ptr() for p in self.parameters)
        dims = [d for head in self.heads for d in (head[0][0].in_features, *(lin.out_features for lin, _ in head))]
        self.widths = (self.heads[0][-1][0].out_features, self.heads[1][-1][0].out_features)
        self.widest = max([1] + [linear.out_features for head in self.heads for linear, _ in head[:-1]])
        self.arguments = (
            (ctypes.c_int * 2)(*map(len, self.heads)),
            (ctypes.c_int * len(dims))(*dims),
            (ctypes.c_void_p * len(layers))(*(linear.weight.data_ptr() for linear, _ in layers)),
            (ctypes.c_void_p * len(layers))(*(None if lin.bias is None else lin.bias.data_ptr() for lin, _ in layers)),
            (ctypes.c_int * len(layers))(*(code for _, code in layers)),
        )

    def current(
        self, lstm: nn.LSTM, chains: tuple[tuple[nn.Module, ...], tuple[nn.Module, ...]], critic_reads_input: bool
    ) -> bool:
        """Whether the plan is for these modules (down to the layers of a ``Sequential``) and their parameters are
        where it found them."""
        return (
            lstm is self.lstm
            and critic_reads_input == self.critic_reads_input
            and _layers(chains) == self.layers
            and tuple(p.data_ptr() for p in self.parameters) == self.keys
        )

    def scratch(self, n: int, like: th.Tensor) -> tuple[th.Tensor, ...]:
        if n not in self.workspace:
            hidden = self.lstm.hidden_size
            sizes = ((n, 4 * hidden), (n, hidden), (n, hidden), (2, n, self.widest))
            self.workspace[n] = tuple(like.new_empty(size) for size in sizes)
        return self.workspace[n]


_PLANS: weakref.WeakKeyDictionary[nn.Module, StepPlan] = weakref.WeakKeyDictionary()


def step_plan(
    owner: nn.Module,
    lstm: nn.LSTM,
    actor: tuple[nn.Module, ...],
    critic: tuple[nn.Module, ...],
    critic_reads_input: bool = False,
) -> StepPlan | None:
    """The :class:`StepPlan` of ``owner``'s ``lstm``, of the ``actor`` head that reads its output and of the
    ``critic`` head that reads it too or, with ``critic_reads_input``, the LSTM's input (chains of ``Linear``
    layers with ``Tanh`` or ``ReLU``, float32 on CPU), kept while it is current; ``None`` where
    :func:`policy_step` does not apply (the LSTM as in :func:`applies`)."""
    plan = _PLANS.get(owner)
    if plan is not None and plan.current(lstm, (actor, critic), critic_reads_input):
        return plan
    weight = lstm.weight_ih_l0
    plain = lstm.num_layers == 1 and not lstm.bidirectional and lstm.proj_size == 0 and not lstm.batch_first
    if not plain or weight.dtype != th.float32 or weight.device.type != "cpu" or not available():
        return None
    actor_layers, critic_layers = head_layers(actor), head_layers(critic)
    if actor_layers is None or critic_layers is None:
        return None
    parameters = [p for head in (actor_layers, critic_layers) for linear, _ in head for p in linear.parameters()]
    if not all(p.dtype == th.float32 and p.device.type == "cpu" and p.is_contiguous() for p in parameters):
        return None
    plan = StepPlan(lstm, _layers((actor, critic)), (actor_layers, critic_layers), critic_reads_input)
    _PLANS[owner] = plan
    return plan


@th.no_grad()
def policy_step(
    plan: StepPlan, x: th.Tensor, states: tuple[th.Tensor, th.Tensor], keep: th.Tensor | None
) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor]:
    """One collection step in one call: ``plan.lstm``'s update on ``x [n, input_size]`` from ``states``
    (``[1, n, hidden]`` each, multiplied by ``keep [n]`` first unless it is ``None``), then the actor head on its
    output and the critic head on its output or on ``x`` (see :func:`applies` for the LSTM). The compiled
    LSTM's and tanh's floats.

    :return: the new hidden and cell states ``[n, hidden]`` and the actor's and critic's outputs
    """
    library = KERNEL.get()
    assert library is not None
    n = x.shape[0]
    hidden = plan.lstm.hidden_size
    x = x.contiguous()
    h0, c0 = (state[0].contiguous() for state in states)
    h, c = x.new_empty(n, hidden), x.new_empty(n, hidden)
    actor, critic = x.new_empty(n, plan.widths[0]), x.new_empty(n, plan.widths[1])
    acts, tcs, hs, work = plan.scratch(n, x)
    outputs = (ctypes.c_void_p * 2)(actor.data_ptr(), critic.data_ptr())
    keep = None if keep is None else keep.to(th.float32).contiguous()
    library.policy_step(
        n, x.shape[1], hidden,
        address(x), address(h0), address(c0), None if keep is None else address(keep),
        *map(address, _step_weights(plan.lstm)),
        *map(address, (h, c, acts, tcs, hs)),
        *plan.arguments,
        outputs, address(work), plan.widest, int(plan.critic_reads_input),
    )  # fmt: skip
    return h, c, actor, critic
