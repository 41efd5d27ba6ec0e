"""Compiled kernels, built on first use: RL²'s LSTM (``sb3_meta/rl2/packed_lstm.cpp``) and the MAML family's
MLP policy step (``sb3_meta/maml/policy_mlp.cpp``).

Each source is plain C++ with a C ABI and no torch headers; its matrix products call the BLAS ``sgemm_`` that
torch's own library exports. It is compiled with the system's C++ compiler (``$CXX`` or ``c++``, about a second)
into ``$SB3_META_CACHE`` (default ``~/.cache/sb3_meta``), once per source, flags, compiler, torch build and CPU
(``-march=native``), atomically (a build goes to a temporary file that is renamed), and loaded with ``ctypes``; a
damaged cache file is rebuilt. Without a compiler, or with ``SB3_META_NATIVE=0`` in the environment, a kernel is
unavailable (a warning says why, once per kernel) and its caller keeps torch's operations.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TypeVar

import torch as th
from torch import nn

FLAGS: tuple[str, ...] = ("-O3", "-march=native", "-fno-math-errno", "-fno-trapping-math", "-ffp-contract=fast")
FLAGS += ("-std=c++17", "-shared", "-fPIC")
#: headers the sources include (``-I`` their folder); part of each build's cache key
HEADERS: tuple[Path, ...] = (Path(__file__).with_name("native_math.h"),)
#: the activation codes the kernels read after a linear layer (``activate`` in ``native_math.h``)
ACTIVATIONS: dict[type[nn.Module], int] = {nn.Identity: 0, nn.Tanh: 1, nn.ReLU: 2}
#: what :func:`fold_activations` keys each linear layer by
Key = TypeVar("Key")
#: ``SB3_META_NATIVE=0`` in the environment turns every compiled kernel off
ENABLED: bool = os.environ.get("SB3_META_NATIVE", "1") != "0"


def fold_activations(
    layers: Iterable[tuple[Key | None, nn.Module]], allow_identity: bool
) -> list[tuple[Key, int]] | None:
    """A chain of layers as the kernels read it: each linear layer's key with the code (:data:`ACTIVATIONS`) of
    the activation that follows it. ``layers`` holds ``(key, layer)`` pairs, the key ``None`` for every layer that
    is not linear. ``None`` when the chain has no linear layer, a layer of another kind, an activation before the
    first linear layer or right after another one, or an ``Identity`` unless ``allow_identity``."""
    folded: list[tuple[Key, int]] = []
    for key, layer in layers:
        if key is not None:
            folded.append((key, 0))
            continue
        code = ACTIVATIONS.get(type(layer))
        if code is None or not folded or (code == 0 and not allow_identity):
            return None
        if code:
            if folded[-1][1]:  # two activations in a row
                return None
            folded[-1] = (folded[-1][0], code)
    return folded or None


def _cpu_identity() -> str:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor() or platform.machine()
    lines = [line for line in text.splitlines() if line.startswith(("model name", "flags"))]
    return "\n".join(sorted(set(lines)))


def compiler() -> str:
    """The C++ compiler's path (``$CXX`` or ``c++``); ``RuntimeError`` when there is none."""
    found = shutil.which(os.environ.get("CXX", "c++"))
    if found is None:
        raise RuntimeError("no C++ compiler found (set CXX, or install g++ or clang++)")
    return found


def torch_lib() -> Path:
    return Path(th.__file__).parent / "lib"


def library_path(source: Path, compiler_path: str) -> Path:
    """Where the build of ``source`` for this compiler, torch build and CPU is cached."""
    key = hashlib.sha256()
    for part in (source.read_bytes(), " ".join(FLAGS).encode(), compiler_path.encode(), th.__version__.encode()):
        key.update(part)
    for header in HEADERS:
        key.update(header.read_bytes())
    key.update(str(torch_lib()).encode() + _cpu_identity().encode())
    cache = Path(os.environ.get("SB3_META_CACHE", Path.home() / ".cache" / "sb3_meta"))
    return cache / f"{source.stem}-{key.hexdigest()[:16]}.so"


def _build(source: Path, compiler_path: str, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as scratch:
        partial = Path(scratch) / target.name
        command = [compiler_path, *FLAGS, f"-I{HEADERS[0].parent}", str(source), "-o", str(partial)]
        command += [f"-L{torch_lib()}", "-ltorch_cpu", f"-Wl,-rpath,{torch_lib()}"]
        result = subprocess.run(command, capture_output=True, text=True, check=False)
        if result.returncode != 0:
            raise RuntimeError(f"{' '.join(command)} failed:\n{result.stderr[-2000:]}")
        os.replace(partial, target)  # atomic: a concurrent build or reader never sees half a file


class Kernel:
    """A compiled source, loaded on first :meth:`get`.

    :param source: the C++ file
    :param declare: sets the ``argtypes``/``restype`` of the library's functions
    :param fallback: what the warning says the caller does instead
    """

    def __init__(self, source: Path, declare: Callable[[ctypes.CDLL], None], fallback: str) -> None:
        self.source = source
        self.declare = declare
        self.fallback = fallback
        self.enabled = ENABLED
        self.reset()

    def reset(self) -> None:
        """Forget the loaded library and any load error (the next :meth:`get` loads again)."""
        self.library: ctypes.CDLL | None = None
        self.error: str | None = None

    def get(self) -> ctypes.CDLL | None:
        """The loaded library, or ``None`` when it is disabled or cannot be built (warning once)."""
        if not self.enabled:
            return None
        if self.library is not None or self.error is not None:
            return self.library
        try:
            compiler_path = compiler()
            target = library_path(self.source, compiler_path)
            if not target.exists():
                _build(self.source, compiler_path, target)
            try:
                library = ctypes.CDLL(str(target))
            except OSError:  # a damaged cache file (the build itself is atomic): build it again
                _build(self.source, compiler_path, target)
                library = ctypes.CDLL(str(target))
            self.declare(library)
            self.library = library
        except (OSError, RuntimeError) as error:
            self.error = str(error)
            warnings.warn(f"the compiled {self.source.name} is unavailable, {self.fallback}: {error}", stacklevel=3)
        return self.library


def address(tensor: th.Tensor) -> int:
    """The tensor's data pointer, for a ``ctypes`` call."""
    return tensor.data_ptr()
