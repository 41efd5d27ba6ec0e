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
from pathlib import Path
from typing import Any, cast

import torch as th
from torch import nn

from sb3_meta.common.native import Kernel, address


def _declare(library: ctypes.CDLL) -> None:
    pointer, integer = ctypes.c_void_p, ctypes.c_int
    library.packed_lstm_forward.argtypes = [integer] * 4 + [pointer] * 15
    library.packed_lstm_backward.argtypes = [integer] * 5 + [pointer] * 11 + [integer] + [pointer] * 4
    library.packed_lstm_forward.restype = library.packed_lstm_backward.restype = None
    library.tanh_forward.argtypes = [ctypes.c_int64, pointer, pointer]
    library.tanh_forward.restype = None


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
    version counters see every in-place change (an optimizer step, ``load_state_dict``) except one made
    through ``.data``, which bypasses them, as it bypasses autograd's own checks."""
    versions = tuple((p.data_ptr(), p._version) for p in lstm.parameters())
    cached = _STEP_WEIGHTS.get(lstm)
    if cached is None or cached[0] != versions:
        w_ih, w_hh, bias = _weights(lstm)
        cached = versions, (w_ih, w_ih.t().contiguous(), w_hh, bias)
        _STEP_WEIGHTS[lstm] = cached
    return cached[1]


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
