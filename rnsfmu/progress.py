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
import threading
import time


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


class BuildProgress:
    """What the FMU builder is doing, on stderr: a reporter for ``rnsfmu.fmu.builder.reporting``.

    Told only of FMUs that are rebuilt (an up-to-date one says nothing): ``building ID (platforms)``, then on a
    terminal a bar over the compile work of that FMU (the bytes of C its compiler processes still have to read)
    with the elapsed time and tqdm's estimate; otherwise a line per compiled file with the elapsed time and an
    estimate of what is left; ``built ID in S s (C generation G s, compiling C s)`` at the end. The estimate comes
    from the compile rate measured so far in this process (``RATE`` bytes of C per second and compiler process
    before the first file)."""

    RATE = 60e3       # bytes of generated C one gcc process compiles per second (-O1/-O2, this project's code)

    def __init__(self, stream=None, enabled: bool = True, jobs: int = 1):
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = bool(enabled)
        self.tty = self.enabled and _is_terminal(self.stream)
        self.jobs = max(int(jobs), 1)
        self.lock = threading.Lock()
        self.rate = self.RATE * self.jobs     # bytes per wall second, all processes together
        self.done_bytes = self.compiled_bytes = 0
        self.total = 0
        self._bar = None
        self._t0 = 0.0
        self.builds: list[dict] = []            # fmu_done infos, in order

    def __call__(self, event: str, info: dict) -> None:
        with self.lock:
            handler = getattr(self, "_on_" + event, None)
            if handler is not None:
                handler(info)

    def _line(self, text: str) -> None:
        if self.enabled:
            say(text, self.stream)

    def _on_fmu(self, info):
        self._t0 = time.perf_counter()
        self._line(f"building {info['fmu']} ({', '.join(info['platforms'])})")

    def _on_codegen(self, info):
        self._line(f"  {info['fmu']}: C generated in {info['seconds']:.1f} s ({info['bytes'] / 1e6:.2f} MB)")

    def _on_compile_plan(self, info):
        self.total = sum(j[3] for j in info["jobs"])
        self.done_bytes = 0
        platforms = sorted({j[0] for j in info["jobs"]})
        self._line(f"  {info['fmu']}: {len(info['jobs'])} compiler processes ({', '.join(platforms)}), "
                   f"estimate ~{self.total / self.rate:.0f} s")
        if self.tty:
            from tqdm import tqdm
            self._bar = tqdm(total=max(self.total, 1), desc=f"{info['fmu']} compiling", file=self.stream,
                             unit="B", unit_scale=True, leave=False, dynamic_ncols=True, mininterval=0.2)

    def _on_compile_start(self, info):
        if not self.tty:
            self._line(f"  {info['fmu']}: compiling {info['file']} for {info['platform']} ({info['arch']})")

    def _on_compile_done(self, info):
        self.done_bytes += info["bytes"]
        elapsed = time.perf_counter() - self._t0
        if self._bar is not None:
            self._bar.update(info["bytes"])
        else:
            left = max(self.total - self.done_bytes, 0) / self.rate
            self._line(f"  {info['fmu']}: {info['file']} for {info['platform']} ({info['arch']}) in "
                       f"{info['seconds']:.1f} s; elapsed {elapsed:.0f} s, ~{left:.0f} s left")

    def _on_fmu_done(self, info):
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        if info.get("compile_wall", 0) > 0.5 and self.total:
            self.rate = self.total / info["compile_wall"]
        self.builds.append(dict(info))
        per = ", ".join(f"{p} {s:.1f} s" for p, s in sorted(info.get("compile", {}).items()))
        self._line(f"built {info['fmu']} in {info['seconds']:.1f} s (C generation {info['codegen']:.1f} s, "
                   f"compiling {info.get('compile_wall', 0):.1f} s; compiler time per platform: {per})")
