"""Torch's intra-op thread count while an algorithm trains: chosen for the policy's size, the caller's restored.

The policies of this package are small (tens of thousands of parameters, batches of a few hundred rows): an
operation finishes in microseconds, and splitting it across threads costs more than it saves, by several times
on a busy machine. ``learn()``, ``adapt()``, ``estimate_meta_gradient()`` and ``evaluate_meta_policy()``
therefore run with :func:`training_thread_count` threads and then put back the count they found, also when
they raise. Building the networks (``_setup_model``, in the constructor and in ``load``) runs with one thread
too, whatever the policy's size: the weight initialisation's QR decompositions (SB3's orthogonal init) took
0.25-0.33 s each with 2 threads on a busy 2-core machine against 0.3 ms with one, about 2 s per model.
An algorithm's ``n_threads`` argument overrides the choice; ``n_threads=torch.get_num_threads()``
leaves torch's setting untouched (no ``torch.set_num_threads`` call at all).

torch 2.13 (CPU build, oneMKL): after any ``torch.set_num_threads(n)`` with ``n > 1`` in a process, batched
``torch.linalg.solve`` (LU) fails ("Pivots given to lu_solve must all be greater or equal to 1"). Restoring a
count above 1 makes such a call, so code of yours that solves batched systems after ``learn()`` should pass
``n_threads=torch.get_num_threads()`` or use a Cholesky solve; this package's linear baseline uses Cholesky.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

import torch as th
from torch import nn

#: A policy with fewer parameters than this trains with one thread on CPU (every default policy of the package
#: has under 100 k); above it, the work per operation can pay for more threads and torch's setting is kept.
ONE_THREAD_MAX_PARAMETERS = 1_000_000

Method = TypeVar("Method", bound=Callable[..., Any])


def check_thread_count(n_threads: int | None) -> None:
    """``ValueError`` unless ``n_threads`` is ``None`` or an integer ≥ 1."""
    if n_threads is not None and (isinstance(n_threads, bool) or not isinstance(n_threads, int) or n_threads < 1):
        raise ValueError(
            f"n_threads must be None (one thread for small policies on CPU) or an integer >= 1, got {n_threads!r}"
        )


def training_thread_count(policy: nn.Module, device: th.device | str, n_threads: int | None = None) -> int | None:
    """The intra-op thread count to train ``policy`` with: ``n_threads`` if given, else 1 on CPU for a policy
    under :data:`ONE_THREAD_MAX_PARAMETERS` parameters; ``None`` (keep torch's setting) otherwise."""
    if n_threads is not None:
        return n_threads
    if th.device(device).type != "cpu":
        return None
    size = sum(parameter.numel() for parameter in policy.parameters())
    return 1 if size < ONE_THREAD_MAX_PARAMETERS else None


@contextmanager
def torch_threads(n_threads: int | None) -> Iterator[None]:
    """Run the block with ``n_threads`` intra-op threads, then restore the previous count (also on an exception).
    ``None``, or the current count, changes nothing."""
    previous = th.get_num_threads()
    if n_threads is None or n_threads == previous:
        yield
        return
    th.set_num_threads(n_threads)
    try:
        yield
    finally:
        th.set_num_threads(previous)


def with_training_threads(method: Method) -> Method:
    """Decorate a method of an algorithm (``self.policy``, ``self.device``, ``self.n_threads``) to run under
    :func:`torch_threads` with the algorithm's :func:`training_thread_count`; before the policy exists (the
    networks being built), with ``n_threads`` or one thread. Nested calls change nothing."""

    @functools.wraps(method)
    def wrapper(self: Any, *args: Any, **kwargs: Any) -> Any:
        policy = getattr(self, "policy", None)
        n_threads = getattr(self, "n_threads", None)
        if policy is None:  # building the networks: small QR decompositions, fastest on one thread
            count: int | None = 1 if n_threads is None else n_threads
        else:
            count = training_thread_count(policy, self.device, n_threads)
        with torch_threads(count):
            return method(self, *args, **kwargs)

    return wrapper  # type: ignore[return-value]
