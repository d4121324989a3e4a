"""Progress of long runs: a tqdm bar on a terminal, a plain line every ``interval`` s otherwise.

``progress=None`` (the default everywhere): a bar when stderr is a terminal, else lines on
stderr at least every :data:`INTERVAL` seconds while the run lasts (a log file or a CI job sees
that the run is alive, and where it is); ``True`` forces the bar or the lines, ``False`` is
silent. A run shorter than the interval prints nothing when not on a terminal.
"""

from __future__ import annotations

import sys
import threading
import time

__all__ = ["progress", "INTERVAL"]

#: Seconds between two progress lines when stderr is not a terminal.
INTERVAL = 10.0


class _Silent:
    def update(self, n: int = 1) -> None:
        pass

    def set_postfix(self, **kwargs) -> None:
        pass

    def set_description(self, desc: str) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Lines(_Silent):
    """A line ``desc: n/total unit (p %), t s, postfix`` every ``interval`` s, from a thread."""

    def __init__(self, total, desc: str, unit: str, interval: float, stream):
        self.total, self.desc, self.unit = total, desc, unit
        self.n, self.postfix, self.stream = 0, "", stream
        self.start = time.perf_counter()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._tick, args=(interval,), daemon=True)
        self._thread.start()

    def _line(self) -> str:
        with self._lock:
            count = (f"{self.n}/{self.total} {self.unit}"
                     + (f" ({100 * self.n / self.total:.0f} %)" if self.total else "")
                     if self.total is not None else f"{self.n} {self.unit}")
            tail = f", {self.postfix}" if self.postfix else ""
            return f"{self.desc}: {count}, {time.perf_counter() - self.start:.0f} s{tail}"

    def _tick(self, interval: float) -> None:
        while not self._stop.wait(interval):
            print(self._line(), file=self.stream, flush=True)

    def update(self, n: int = 1) -> None:
        with self._lock:
            self.n += n

    def set_postfix(self, refresh: bool = False, **kwargs) -> None:
        with self._lock:
            self.postfix = ", ".join(f"{k}={v}" for k, v in kwargs.items())

    def set_description(self, desc: str) -> None:
        with self._lock:
            self.desc = desc

    def close(self) -> None:
        self._stop.set()


def progress(total: int | None = None, desc: str = "", unit: str = "it",
             enabled: bool | None = None, *, interval: float = INTERVAL, stream=None):
    """A progress reporter with ``update``, ``set_postfix``, ``set_description``, ``close``.

    ``enabled``: None (default) a tqdm bar on a terminal, else lines every ``interval`` s on
    ``stream`` (stderr); True the same even when tqdm is missing (lines); False silent.
    """
    stream = sys.stderr if stream is None else stream
    if enabled is False:
        return _Silent()
    if stream.isatty():
        try:
            from tqdm.auto import tqdm
        except ImportError:  # pragma: no cover - tqdm is a dependency
            pass
        else:
            return tqdm(total=total, desc=desc, unit=unit, leave=False, file=stream)
    return _Lines(total, desc, unit, interval, stream)
