"""Progress bars on stderr (tqdm behind one small interface), shown only on a terminal.

A bar stays silent when disabled, when its stream is not a terminal, or until the task has run for
``delay`` seconds (so short runs print nothing). Use::

    with Progress(total, label="study1-rns") as bar:
        for k in range(total):
            ...
            bar.update(k + 1)          # how many are done (not an increment)

``leave`` (tqdm's): None keeps the finished bar on screen unless it was nested under another one (a run's bar
under ``rnsfmu report``'s). ``say(text)`` prints one line on stderr without tearing a bar that is being drawn.
"""
from __future__ import annotations

import sys


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


class Progress:
    def __init__(self, total: int, label: str = "", enabled: bool = True, delay: float = 1.0, stream=None,
                 width: int | None = None, leave: bool | None = None, unit: str = "step"):
        self.total = max(int(total), 1)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = bool(enabled) and _is_terminal(self.stream)
        self._bar = None
        if self.enabled:
            from tqdm import tqdm
            self._bar = tqdm(total=self.total, desc=label or None, file=self.stream, delay=delay, leave=leave,
                             unit=unit, ncols=width, dynamic_ncols=width is None, mininterval=0.1)

    def update(self, done: int):
        """``done`` of ``total`` are finished."""
        bar = self._bar
        if bar is None:
            return
        step = min(int(done), self.total) - bar.n
        if step > 0:
            bar.update(step)

    def close(self):
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def say(text: str, stream=None) -> None:
    """One line on stderr (through tqdm when a bar may be on screen, so the bar is redrawn below it)."""
    stream = stream if stream is not None else sys.stderr
    if _is_terminal(stream):
        from tqdm import tqdm
        tqdm.write(text, file=stream)
    else:
        print(text, file=stream, flush=True)
