"""Progress on the terminal: a one-line bar on a TTY, plain periodic lines elsewhere (under
`ray job submit`, CI, a pipe), nothing with --quiet."""

from __future__ import annotations

import shutil
import sys
import time
from typing import Any, TextIO


def _fmt(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def _duration(seconds: float | None) -> str:
    if seconds is None or seconds != seconds or seconds == float("inf"):
        return "?"
    seconds = int(seconds)
    hours, rest = divmod(seconds, 3600)
    return f"{hours}h{rest // 60:02d}m" if hours else f"{rest // 60}m{rest % 60:02d}s"


class Progress:
    """Call `update(row)` after every iteration and `close()` at the end."""

    def __init__(
        self,
        iterations: int | None,
        timesteps: int | None,
        stream: TextIO | None = None,
        quiet: bool = False,
        tty: bool | None = None,
        every_s: float = 10.0,
        start_iteration: int = 0,
        start_timesteps: int = 0,
    ):
        self.iterations, self.timesteps = iterations, timesteps
        self.stream = stream or sys.stdout
        self.quiet = quiet
        self.tty = self.stream.isatty() if tty is None else tty
        self.every_s = every_s
        self._last_line = -float("inf")
        self._bar_shown = False
        self._start = time.monotonic()
        self._start_state = (start_iteration, start_timesteps)  # where this process began (a resume)

    def fraction(self, row: dict[str, Any]) -> float:
        parts = []
        if self.iterations:
            parts.append(row["iteration"] / self.iterations)
        if self.timesteps:
            parts.append(row["timesteps"] / self.timesteps)
        return min(1.0, max(parts)) if parts else 0.0

    def eta_s(self, row: dict[str, Any]) -> float | None:
        elapsed = time.monotonic() - self._start
        done_iterations = row["iteration"] - self._start_state[0]
        done_steps = row["timesteps"] - self._start_state[1]
        if elapsed <= 0 or done_iterations <= 0:
            return None
        etas = []
        if self.iterations:
            etas.append((self.iterations - row["iteration"]) * elapsed / done_iterations)
        if self.timesteps and done_steps > 0:
            etas.append(max(0, self.timesteps - row["timesteps"]) * elapsed / done_steps)
        return min(etas) if etas else None

    def line(self, row: dict[str, Any]) -> str:
        return (
            f"iter {row['iteration']:5d}  steps {row['timesteps']:>11,}  eval {_fmt(row['eval_return'], '9.1f')}  "
            f"train mean {_fmt(row['train_return_mean'], '9.1f')}  max {_fmt(row['train_return_max'], '9.1f')}  "
            f"{_fmt(row['steps_per_s'], ',.0f')} steps/s  ETA {_duration(self.eta_s(row))}"
        )

    def update(self, row: dict[str, Any]) -> None:
        if self.quiet:
            return
        if self.tty:
            width = 24
            filled = int(round(self.fraction(row) * width))
            bar = "#" * filled + "." * (width - filled)
            text = f"[{bar}] {self.fraction(row):4.0%} {self.line(row)}"
            columns = shutil.get_terminal_size((200, 24)).columns
            # NOTE: a line wider than the terminal wraps, and \r would then redraw only its tail
            self.stream.write(f"\r{text[: max(columns - 1, 20)]}\033[K")
            self.stream.flush()
            self._bar_shown = True
            return
        now = time.monotonic()
        if now - self._last_line >= self.every_s or self.fraction(row) >= 1.0:
            self.stream.write(self.line(row) + "\n")
            self.stream.flush()
            self._last_line = now

    def message(self, text: str) -> None:
        """A line that does not destroy the bar."""
        if self.quiet:
            return
        if self.tty and self._bar_shown:
            self.stream.write("\n")
            self._bar_shown = False
        self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self._bar_shown and not self.quiet:
            self.stream.write("\n")
            self.stream.flush()
            self._bar_shown = False
