"""``smdob run``'s progress line (rich), on a terminal only: logs stay plain."""

from __future__ import annotations

import sys

PROGRESS_S = 10.0  # runs at least this long show a progress line on a terminal


class RunProgress:
    """``smdob run``'s progress line on a terminal: the plant's time against the duration."""

    @classmethod
    def on_terminal(cls, duration_s) -> RunProgress | None:
        """One for a run of at least :data:`PROGRESS_S` whose stderr is a terminal, else None."""
        return cls(duration_s) if duration_s and duration_s >= PROGRESS_S and sys.stderr.isatty() else None

    def __init__(self, duration_s: float):
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        self.duration = float(duration_s)
        self._bar = Progress(TextColumn("run"), BarColumn(), TextColumn("{task.completed:.1f} / {task.total:g} s"),
                             TimeRemainingColumn(), transient=True)  # fmt: skip
        self._task = self._bar.add_task("", total=self.duration)
        self._bar.start()

    def at(self, seconds: float) -> None:
        self._bar.update(self._task, completed=min(max(seconds, 0.0), self.duration))

    def stop(self) -> None:
        self._bar.stop()
