"""Progress of long computations, on stderr, with no dependency.

``Progress(total, description)`` draws one line,
``description [########........] 3/8  41 s, ~68 s left  message``, and
rewrites it in place (carriage return) where the stream is a terminal or a
Jupyter kernel's output, which both render ``\\r``; into a file or pipe it
writes one line per step, so logs stay readable. It is driven as
``update(done, total, message)``, the signature of the ``progress`` callables
that :func:`~adhesive_shell.sweep.phase_diagrams` accepts.

Every long entry point takes ``progress``: ``True`` (a bar), ``False`` (silent),
``None`` (the entry point's default), or any callable
``progress(done, total, message)``. Defaults: the command line always shows
progress; in Python, ``phase_diagrams``, ``branch_study``, ``reproduce`` and
``fit`` show it when the computation has more than one step (chunks, starts),
since each step is seconds to minutes and a silent notebook cell looks hung.
"""

from __future__ import annotations

import sys
import time

__all__ = ["Progress", "resolve_progress"]


def _in_place(stream) -> bool:
    if "ipykernel" in sys.modules and stream in (sys.stderr, sys.stdout):
        return True
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty())


class Progress:
    """A text progress bar for ``total`` steps (module docstring).

    Args:
      total: number of steps (> 0).
      description: the label in front of the bar.
      stream: where to write (default ``sys.stderr``, looked up at each write).
      width: characters of the bar.
    """

    def __init__(self, total: int | None = None, description: str = "", stream=None,
                 width: int = 20):
        self.total = total
        self.description = description
        self._stream = stream
        self.width = width
        self.start = time.perf_counter()
        self._last_len = 0

    @property
    def stream(self):
        return sys.stderr if self._stream is None else self._stream

    def __call__(self, done: int, total: int | None = None, message: str = "") -> None:
        """Report ``done`` of ``total`` steps finished (``total`` defaults to the
        constructor's), with an optional message."""
        total = self.total if total is None else total
        self.total = total
        frac = min(max(done / total, 0.0), 1.0) if total else 0.0
        filled = int(round(self.width * frac))
        elapsed = time.perf_counter() - self.start
        left = f", ~{elapsed * (total - done) / done:.0f} s left" if 0 < done < total else ""
        label = f"{self.description} " if self.description else ""
        line = (f"{label}[{'#' * filled}{'.' * (self.width - filled)}] {done}/{total}  "
                f"{elapsed:.0f} s{left}" + (f"  {message}" if message else ""))
        stream = self.stream
        if _in_place(stream):
            pad = " " * max(self._last_len - len(line), 0)
            stream.write("\r" + line + pad + ("\n" if done >= total else ""))
            self._last_len = len(line)
        else:
            stream.write(line + "\n")
        stream.flush()


def _silent(done, total=None, message=""):
    return None


def resolve_progress(progress, steps: int, description: str = ""):
    """The ``progress(done, total, message)`` callable an entry point uses.

    ``True``: a :class:`Progress` bar; ``False``: silence; ``None``: a bar when
    there is more than one step (``steps > 1``), else silence; a callable is
    used as it is. Anything else raises ValueError naming the value.
    """
    if progress is None:
        progress = steps > 1
    if progress is True:
        return Progress(steps, description)
    if progress is False:
        return _silent
    if callable(progress):
        return progress
    raise ValueError(f"progress must be True, False, None or a callable "
                     f"progress(done, total, message), got progress={progress!r}")
