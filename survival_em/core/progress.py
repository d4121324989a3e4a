"""Progress of long runs: live on a terminal, a plain line every ``interval`` s otherwise.

``progress=None`` (the default everywhere): on a terminal (stderr), a tqdm bar when the run
has a ``total``, and a status line ``desc (t s)`` rewritten in place every second when it has
none (a stage of unknown length); elsewhere, lines on stderr at least every :data:`INTERVAL`
seconds while the run lasts (a log file or a CI job sees that the run is alive, and where it
is), never wider than :func:`survival_em.core.display.terminal_width`. ``True`` forces the
live display or the lines, ``False`` is silent. A run shorter than the interval prints
nothing when not on a terminal.

The line of a counted run reads ``desc: n/total unit (p %), t s, postfix``; of a run without
a total ``desc (t s)``, or ``desc: n unit, t s`` once something was counted.

:func:`notice` puts a note beside every open display while a stage that no counter sees is
under way: the kernels call it while numba compiles (``compiling kernels, once per
install``), so a run does not seem to hang at ``0/20 it``.
"""

from __future__ import annotations

import sys
import threading
import time
import weakref

from survival_em.core.display import _isatty, fit, terminal_width

__all__ = ["progress", "notice", "INTERVAL", "REFRESH"]

#: Seconds between two progress lines when stderr is not a terminal.
INTERVAL = 10.0
#: Seconds between two redraws of a terminal's status line (its clock).
REFRESH = 1.0


#: The open displays (:func:`notice` writes beside them) and the note now shown.
_OPEN: weakref.WeakSet = weakref.WeakSet()
#: Each open display's own description, before a notice is appended to it.
_BASE_DESC: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_NOTE = {"text": ""}


def notice(text: str | None) -> None:
    """Show ``text`` beside every open progress display now, and on those opened while it is
    set (None or "": take it away). A terminal's line is redrawn at once; elsewhere a line is
    printed at once, so a log shows the note even when the stage is shorter than the
    interval."""
    text = text or ""
    if text == _NOTE["text"]:
        return
    _NOTE["text"] = text
    for display in list(_OPEN):
        _show(display, text)


def _show(display, text: str) -> None:
    if isinstance(display, _Silent):
        display.note(text)
        return
    if getattr(display, "disable", False):  # a closed tqdm bar
        return
    base = _BASE_DESC.get(display)
    if base is None:
        base = _BASE_DESC[display] = display.desc
    display.set_description_str(f"{base} ({text})" if text else base)


def _opened(display):
    _OPEN.add(display)
    if _NOTE["text"]:
        _show(display, _NOTE["text"])
    return display


class _Silent:
    def note(self, text: str) -> None:
        pass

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


def _count(n: int, total: int | None, unit: str) -> str:
    """``n/total unit (p %)``, ``n unit``, or "" when nothing has a count."""
    if total is not None:
        return (f"{n}/{total} {unit}".rstrip() + (f" ({100 * n / total:.0f} %)" if total else ""))
    return f"{n} {unit}".rstrip() if n else ""


class _Lines(_Silent):
    """A line every ``interval`` s, from a thread (module docstring for its form)."""

    def __init__(self, total, desc: str, unit: str, interval: float, stream):
        self.total, self.desc, self.unit = total, desc, unit
        self.n, self.postfix, self.stream, self._note, self._noted = 0, "", stream, "", set()
        self.start = time.perf_counter()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._tick, args=(interval,), daemon=True)
        self._thread.start()

    def _line(self) -> str:
        with self._lock:
            count = _count(self.n, self.total, self.unit)
            seconds = f"{time.perf_counter() - self.start:.0f} s"
            head = f"{self.desc}: {count}, {seconds}" if count else f"{self.desc} ({seconds})"
            tail = f", {self.postfix}" if self.postfix else ""
            note = f" ({self._note})" if self._note else ""
            return fit(head + note + tail, terminal_width(self.stream))

    def _tick(self, interval: float) -> None:
        while not self._stop.wait(interval):
            print(self._line(), file=self.stream, flush=True)

    def note(self, text: str) -> None:
        with self._lock:
            self._note = text
            first = text and text not in self._noted
            self._noted.add(text)
        if first and not self._stop.is_set():  # once per note: a log is not flooded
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


class _Status(_Silent):
    """On a terminal, a run without a total: ``desc (t s)`` redrawn every :data:`REFRESH` s.

    A tqdm instance without a bar, so that bars opened meanwhile (EM's) stack below it rather
    than overwrite it; the description is cut to the terminal's width.
    """

    def __init__(self, tqdm, desc: str, unit: str, stream):
        self.stream, self._desc, self._note = stream, desc, ""
        self._bar = tqdm(total=None, desc=self._fit(desc), unit=unit, leave=False, file=stream,
                         bar_format="{desc} ({elapsed_s:.0f} s){postfix}")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._tick, daemon=True)
        self._thread.start()

    def _fit(self, desc: str) -> str:
        return fit(desc, terminal_width(self.stream) - 12)  # room for " (9999 s)"

    def _tick(self) -> None:
        while not self._stop.wait(REFRESH):
            self._bar.refresh()

    def update(self, n: int = 1) -> None:
        self._bar.update(n)

    def set_postfix(self, refresh: bool = True, **kwargs) -> None:
        self._bar.set_postfix(refresh=refresh, **kwargs)

    def set_description(self, desc: str) -> None:
        self._desc = desc
        self._bar.set_description_str(self._fit(f"{desc} ({self._note})" if self._note else desc))

    def note(self, text: str) -> None:
        self._note = text
        self.set_description(self._desc)

    def close(self) -> None:
        self._stop.set()
        self._bar.close()


def progress(total: int | None = None, desc: str = "", unit: str = "it",
             enabled: bool | None = None, *, interval: float = INTERVAL, stream=None):
    """A progress reporter with ``update``, ``set_postfix``, ``set_description``, ``close``.

    ``enabled``: None (default) live on a terminal (a tqdm bar with a ``total``, a status
    line without), else lines every ``interval`` s on ``stream`` (stderr); True the same even
    when tqdm is missing (lines); False silent.
    """
    stream = sys.stderr if stream is None else stream
    if enabled is False:
        return _Silent()
    if _isatty(stream):
        try:
            from tqdm.auto import tqdm
        except ImportError:  # pragma: no cover - tqdm is a dependency
            pass
        else:
            if total is None:
                return _opened(_Status(tqdm, desc, unit, stream))
            return _opened(tqdm(total=total, desc=desc, unit=unit, leave=False, file=stream,
                                dynamic_ncols=True))
    return _opened(_Lines(total, desc, unit, interval, stream))
