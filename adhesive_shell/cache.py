"""The persistent compilation cache: XLA programs kept on disk, so that the
next run, and every worker process of this one, loads a program compiled
before instead of compiling it again.

The command line turns it on (:func:`enable_compilation_cache`, before JAX
compiles anything); a script or notebook calls the function itself. Where:

* ``JAX_COMPILATION_CACHE_DIR`` (JAX's own setting), if set: used as it is;
* else ``ADHESIVE_SHELL_CACHE`` if set: a directory, or ``off`` (also ``0``,
  ``no``, ``false``, empty) for no cache;
* else ``$XDG_CACHE_HOME/adhesive_shell/jax`` (``~/.cache/adhesive_shell/jax``).

Every program is kept, however quick its compilation (JAX's default keeps
those over 1 s only): a fit compiles dozens of programs of a fraction of a
second each. The results are the same with the cache and without: a cached
program is the program compiled (``tests/test_cli.py`` checks it). XLA checks
that a cached CPU program suits the machine loading it and recompiles where
not, so a directory shared by machines of different CPUs costs compilations,
not wrong code. A cache that cannot be created is no error: the programs are
compiled as without one. The entries are small (about 1.4 MB for a fit of
the paper's mesh); delete the directory to reclaim them.
"""

from __future__ import annotations

import os
import sys

__all__ = ["ENV", "default_directory", "enable_compilation_cache"]

#: The environment variable naming the cache directory, or ``off``.
ENV = "ADHESIVE_SHELL_CACHE"
_OFF = ("", "0", "off", "no", "false", "none")
_DEFAULT = object()


def default_directory() -> str | None:
    """The directory :func:`enable_compilation_cache` uses by default (module
    docstring), or None where ``ADHESIVE_SHELL_CACHE`` turns the cache off."""
    given = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if given:
        return given
    value = os.environ.get(ENV)
    if value is not None:
        return None if value.strip().lower() in _OFF else os.path.expanduser(value)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "adhesive_shell", "jax")


def enable_compilation_cache(directory=_DEFAULT) -> str | None:
    """Keep compiled programs in ``directory`` (default
    :func:`default_directory`; None: no cache) and load them from there.

    Call it before the first compilation: JAX reads the setting when it
    compiles first. A directory JAX was already given
    (``JAX_COMPILATION_CACHE_DIR`` or ``jax.config``) is kept. Worker
    processes started afterwards (:mod:`~adhesive_shell.parallel`) use the
    same directory. Returns the directory in use, or None for none (also
    where it cannot be created or written)."""
    if "jax" in sys.modules:
        import jax

        if jax.config.jax_compilation_cache_dir:
            return jax.config.jax_compilation_cache_dir
    if directory is _DEFAULT:
        directory = default_directory()
    if directory is None:
        return None
    directory = os.path.abspath(os.fspath(directory))
    try:
        os.makedirs(directory, exist_ok=True)
    except OSError:
        return None
    if not os.access(directory, os.W_OK | os.X_OK):
        return None
    # Environment for this process's JAX if not imported yet, and for every
    # process it starts (spawned workers import JAX afresh).
    os.environ["JAX_COMPILATION_CACHE_DIR"] = directory
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    if "jax" in sys.modules:
        import jax

        jax.config.update("jax_compilation_cache_dir", directory)
        jax.config.update("jax_persistent_cache_min_compile_time_secs",
                          float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))
    return directory
