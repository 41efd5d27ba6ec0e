"""Learning-rate and clip-range schedules that pickle by reference to sb3_meta alone.

SB3 pickles a schedule with the model, by reference to its class: rl-zoo3's ``lin_<value>`` schedules point to
``rl_zoo3.utils`` and make every model trained with them need rl-zoo3 to load. The zoo launcher of
:mod:`sb3_meta.zoo` builds these instead.
"""

from __future__ import annotations


class LinearSchedule:
    """A value that moves linearly from ``initial_value`` (start of training) to ``final_value`` (end).

    Called, as every SB3 schedule, with the remaining progress (1 at the start, 0 at the end).

    :param initial_value: the value at the start of training
    :param final_value: the value at the end of training (rl-zoo3's ``lin_`` schedules end at 0)
    """

    def __init__(self, initial_value: float, final_value: float = 0.0) -> None:
        self.initial_value = float(initial_value)
        self.final_value = float(final_value)

    def __call__(self, progress_remaining: float) -> float:
        return self.final_value + progress_remaining * (self.initial_value - self.final_value)

    def __repr__(self) -> str:
        return f"LinearSchedule(initial_value={self.initial_value}, final_value={self.final_value})"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, LinearSchedule):
            return NotImplemented
        return (self.initial_value, self.final_value) == (other.initial_value, other.final_value)

    def __hash__(self) -> int:
        return hash((self.initial_value, self.final_value))


def parse_schedule(value: str) -> LinearSchedule:
    """A schedule from rl-zoo3's string form: ``"lin_<initial value>"`` (linear to 0), for instance ``"lin_1e-3"``.

    :raises ValueError: for any other string, naming the accepted form
    """
    kind, _, number = value.partition("_")
    try:
        initial_value = float(number)
    except ValueError:
        initial_value = None
    if kind != "lin" or initial_value is None:
        raise ValueError(f"Unknown schedule {value!r}: write a number, or 'lin_<initial value>' such as 'lin_1e-3'")
    return LinearSchedule(initial_value)
