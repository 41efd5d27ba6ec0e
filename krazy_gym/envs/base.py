"""The task-distribution protocol shared by the krazy_gym envs."""

from __future__ import annotations

from typing import Any, ClassVar, cast

import gymnasium as gym


class TaskEnv(gym.Env):
    """``sample_tasks`` / ``set_task`` / ``get_task`` over a seeded task stream (``self.np_random``).

    Until a task is fixed, every reset draws a new one; a fixed task repeats at every reset; ``None`` unfixes.
    Subclasses set :attr:`task_class` and :attr:`task_noun` and implement :meth:`draw_task`.
    """

    task_class: ClassVar[type]
    task_noun: ClassVar[str]  # how errors name a task's extent: "task's board", "maze"
    size: int
    _fixed_task: Any = None
    _task: Any = None

    def draw_task(self) -> Any:
        raise NotImplementedError

    def sample_tasks(self, n: int) -> list[Any]:
        """Draw ``n`` tasks from the env's seeded task stream."""
        return [self.draw_task() for _ in range(int(n))]

    def set_task(self, task: Any) -> None:
        """Fix the task of every following reset (``None`` unfixes: each reset then draws a new task)."""
        self._fixed_task = None if task is None else self.check_task(task)

    def get_task(self) -> Any:
        """The fixed task, else the current episode's (``None`` before the first reset)."""
        return self._fixed_task if self._fixed_task is not None else self._task

    def check_task(self, task: Any) -> Any:
        """``task`` if this env can play it; a task of another kind or board size is refused, not adopted."""
        if not isinstance(task, self.task_class):
            raise ValueError(f"expected a {self.task_class.__name__}, got {type(task).__name__}")
        size = cast(Any, task).size
        if size != self.size:
            raise ValueError(
                f"the {self.task_noun} is {size}x{size} but this env's is {self.size}x{self.size}; "
                f"make the env with size={size} or draw tasks from this env"
            )
        return task

    def _next_task(self, options: dict[str, Any] | None = None) -> Any:
        """The next episode's task: ``options["task"]`` (which fixes it), the fixed one, else a new draw."""
        if options and options.get("task") is not None:
            self.set_task(options["task"])
        return self._fixed_task if self._fixed_task is not None else self.draw_task()
