"""Hyperparameter ranges for the paper's repetition protocol (Appendix C), read from a YAML file and checked.

The file maps each algorithm (``maml``, ``emaml``, ``rl2``, ``erl2``) to the constructor arguments sampled for
each repetition, each with its range::

    maml:
      gamma: [0.95, 1.0]                          # uniform over [low, high]; integers if the argument is one
      inner_lr: {low: 0.01, high: 0.5, log: true}  # uniform over log(low)..log(high)
      inner_algo: {choices: [vpg, ppo]}            # one of the values, each as likely

YAML anchors and merge keys (``emaml: *maml``) work. Whether a range is of integers follows the argument's
default in the algorithm's signature (``meta_steps: [1, 20]`` is an integer range, ``gamma: [0, 1]`` a float
one); a default of ``None`` gives floats unless both bounds are integers. Every argument that is not sampled keeps
the budget's value. ``zoo_hyperparams/paper_ranges.yml`` (:data:`DEFAULT_RANGES`) holds the paper's ranges.

:func:`load_ranges` refuses, naming the file, the algorithm and the entry: an unknown algorithm or argument, an
argument the protocol fixes (``n_tasks``, ``n_envs``, ...), an empty, zero-width or inverted range, a log range
that is not positive, non-integer bounds of an integer argument, and a range over a boolean or text argument
(those take ``choices``).
"""

from __future__ import annotations

import difflib
import inspect
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sb3_meta.experiments.budgets import ALGORITHMS

#: the paper's ranges (Appendix B), used by ``--sample-hyperparameters`` without a file
DEFAULT_RANGES = Path(__file__).resolve().parents[2] / "zoo_hyperparams" / "paper_ranges.yml"

#: constructor arguments that the protocol or the runner sets, so that a range file cannot sample them
PROTOCOL_ARGUMENTS = frozenset(
    {
        "policy",
        "env",
        "seed",
        "device",
        "verbose",
        "tensorboard_log",
        "stats_window_size",
        "_init_setup_model",
        "policy_kwargs",
        "env_kwargs",
        "n_tasks",
        "n_envs",
        "eval_freq",
        "n_eval_tasks",
        "eval_task_seed",
    }
)

Choice = str | int | float | bool | None


@dataclass(frozen=True)
class Range:
    """One hyperparameter's range: uniform over ``[low, high]`` (over its logarithm with ``log``; whole numbers with
    ``integer``), or over ``choices``."""

    low: float | None = None
    high: float | None = None
    log: bool = False
    integer: bool = False
    choices: tuple[Choice, ...] | None = None

    def distribution(self) -> Any:
        """The matching ``optuna.distributions`` object."""
        from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution

        if self.choices is not None:
            return CategoricalDistribution(self.choices)
        assert self.low is not None and self.high is not None
        if self.integer:
            return IntDistribution(int(self.low), int(self.high), log=self.log)
        return FloatDistribution(float(self.low), float(self.high), log=self.log)

    def describe(self) -> str:
        """``[0.95, 1]``, ``[0.01, 0.5] (log)`` or ``{vpg, ppo}``."""
        if self.choices is not None:
            return "{" + ", ".join(map(str, self.choices)) + "}"
        return f"[{self.low:g}, {self.high:g}]" + (" (log)" if self.log else "")

    def as_json(self) -> dict[str, Any]:
        if self.choices is not None:
            return {"choices": list(self.choices)}
        return {"low": self.low, "high": self.high, "log": self.log, "integer": self.integer}


#: algorithm -> argument -> range
Ranges = dict[str, dict[str, Range]]


def sampleable_arguments(algo: str) -> dict[str, Any]:
    """The constructor arguments of ``algo`` that a range file may sample, with their defaults (following
    ``**kwargs`` up the class hierarchy, as ``EMAML`` passes them to ``MAML``)."""
    arguments: dict[str, Any] = {}
    for cls in ALGORITHMS[algo].__mro__:
        if "__init__" not in vars(cls):
            continue
        parameters = inspect.signature(cls.__init__).parameters.values()  # type: ignore[misc]
        for parameter in parameters:
            if parameter.kind in (parameter.POSITIONAL_OR_KEYWORD, parameter.KEYWORD_ONLY):
                arguments.setdefault(parameter.name, _type_default(parameter))
        if not any(parameter.kind == parameter.VAR_KEYWORD for parameter in parameters):
            break
    arguments.pop("self", None)
    return {name: default for name, default in arguments.items() if name not in PROTOCOL_ARGUMENTS}


def _type_default(parameter: inspect.Parameter) -> Any:
    """The default that decides how a range of ``parameter`` is read: its own, except that a text default of an
    argument that also takes a float (EMAML's ``exploration_weight: float | str = "paper"``) reads as a float."""
    default = parameter.default
    if isinstance(default, str) and "float" in str(parameter.annotation):
        return 0.0
    return default


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def parse_range(where: str, default: Any, spec: Any) -> Range:
    """One entry of a range file; ``where`` names it in errors, ``default`` is the argument's default."""
    if isinstance(spec, dict):
        unknown = set(spec) - {"low", "high", "log", "choices"}
        if unknown:
            raise ValueError(f"{where}: unknown keys {sorted(unknown)}: use low/high (and log: true), or choices")
        if "choices" in spec:
            if set(spec) != {"choices"}:
                raise ValueError(f"{where}: give either choices or low/high, not both")
            choices = spec["choices"]
            if not isinstance(choices, list) or not choices:
                raise ValueError(f"{where}: choices is empty: list at least one value, e.g. choices: [vpg, ppo]")
            if any(not isinstance(value, Choice) for value in choices):
                raise ValueError(f"{where}: choices must be numbers, text, booleans or null, got {choices!r}")
            if len(set(map(repr, choices))) < len(choices):
                raise ValueError(f"{where}: choices {choices!r} repeat a value: list each once")
            return Range(choices=tuple(choices))
        if "low" not in spec or "high" not in spec:
            raise ValueError(f"{where}: a range needs both low and high, got {spec!r}")
        low, high, log = spec["low"], spec["high"], spec.get("log", False)
        if not isinstance(log, bool):
            raise ValueError(f"{where}: log must be true or false, got {log!r}")
    elif isinstance(spec, list):
        if len(spec) != 2:
            raise ValueError(
                f"{where}: the range {spec!r} is empty or malformed: give [low, high] (two numbers, low < high)"
            )
        (low, high), log = spec, False
    else:
        raise ValueError(f"{where}: {spec!r} is not a range: give [low, high], {{low:, high:, log:}} or {{choices:}}")
    if isinstance(default, bool | str):
        raise ValueError(
            f"{where}: a {type(default).__name__} argument takes choices, not a numeric range (e.g. choices: "
            f"[{default!r}, ...])"
        )
    if not (_number(low) and _number(high)):
        raise ValueError(f"{where}: the bounds must be finite numbers, got low {low!r}, high {high!r}")
    if low > high:
        raise ValueError(f"{where}: the range [{low}, {high}] is inverted: write the lower bound first")
    if low == high:
        raise ValueError(
            f"{where}: the range [{low}, {high}] is empty (zero width): widen it, or drop the entry to keep the "
            "budget's value"
        )
    if log and low <= 0:
        raise ValueError(f"{where}: a log range needs low > 0, got {low}")
    integer = isinstance(default, int) or (default is None and isinstance(low, int) and isinstance(high, int))
    if integer and not (isinstance(low, int) and isinstance(high, int)):
        raise ValueError(f"{where}: the argument is an integer: give integer bounds, got [{low}, {high}]")
    return Range(low=low, high=high, log=log, integer=integer)


def load_ranges(path: Path | str, algos: list[str] | None = None) -> Ranges:
    """The ranges of the YAML file ``path``, every entry checked (see the module docstring).

    :param algos: algorithms that must have ranges in the file (the ones about to run)
    :raises ValueError: naming the file, the algorithm and the entry at fault
    """
    import yaml  # PyYAML comes with the zoo extra, as Optuna does

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as error:
        raise ValueError(f"range file {path} cannot be read ({error.strerror}): pass an existing YAML file") from error
    except yaml.YAMLError as error:
        raise ValueError(f"range file {path} is not valid YAML: {error}") from error
    if not isinstance(data, dict) or not data:
        raise ValueError(f"range file {path} must map algorithms ({', '.join(ALGORITHMS)}) to ranges")
    ranges: Ranges = {}
    for algo, entries in data.items():
        if algo not in ALGORITHMS:
            raise ValueError(f"range file {path}: unknown algorithm {algo!r}: choose among {', '.join(ALGORITHMS)}")
        if not isinstance(entries, dict) or not entries:
            raise ValueError(f"range file {path}: {algo} must map hyperparameters to ranges, got {entries!r}")
        arguments = sampleable_arguments(algo)
        ranges[algo] = {}
        for name, spec in entries.items():
            where = f"range file {path}: {algo}.{name}"
            if name in PROTOCOL_ARGUMENTS:
                raise ValueError(f"{where}: {name!r} is set by the experiment's protocol, not sampled: drop it")
            if name not in arguments:
                close = difflib.get_close_matches(str(name), list(arguments), n=1)
                hint = f"did you mean {close[0]!r}? " if close else ""
                raise ValueError(
                    f"{where}: unknown hyperparameter {name!r}: {hint}{ALGORITHMS[algo].__name__} takes "
                    f"{', '.join(sorted(arguments))}"
                )
            ranges[algo][name] = parse_range(where, arguments[name], spec)
    missing = [algo for algo in algos or [] if algo not in ranges]
    if missing:
        raise ValueError(
            f"range file {path} has no ranges for {', '.join(missing)}: add a section for each algorithm that runs, "
            "or leave it out of --algos"
        )
    return ranges
