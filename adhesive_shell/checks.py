"""Input validation shared by every public entry point.

Contract
--------
Each helper takes a value and the name the user knows it by, returns the value
in canonical form (a Python ``float``/``int``, or a float64 NumPy array), and
raises ``ValueError`` naming the value when it is out of range. They use NumPy
only, never JAX (``single_params`` lists a pytree's leaves with
``jax.tree_util``, which compiles nothing), so an entry point that calls them
first raises before anything is traced or compiled (tests/test_bad_input.py
counts compilations to prove it).

Decisions (docs/guide/extremes.md):

* Numbers must be real numbers: ``bool``, ``str``, ``None`` and complex values
  are refused rather than coerced (``float("1e-6")`` or ``np.asarray(1+2j,
  float)`` would silently accept a typo or drop an imaginary part).
* Counts (``nu``, ``max_iterations``, ``k`` ...) must be integers: 2.5 is
  refused, not truncated.
* Bead coordinates (``x0``, ``positions``) must be a float array: an integer
  array is refused (it is almost always a mistake, e.g. a mask or an index
  array passed in the wrong slot); a Python list of floats is fine.
"""

from __future__ import annotations

import numbers
import os

import numpy as np

__all__ = ["BadInput", "real", "integer", "real_array", "float_array", "instance", "choice",
           "writable_directory", "readable_file", "positions", "single_params"]


class BadInput(ValueError):
    """A value or a file the caller gave is wrong (not a bug in the package).

    A ValueError, so ``except ValueError`` still catches it. The command line
    reports it as one line with exit status 2; any other exception there is
    an internal error and keeps its traceback."""


def _is_real_number(value) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return False
    if isinstance(value, numbers.Real):
        return True
    return (isinstance(value, np.ndarray) and value.ndim == 0
            and value.dtype.kind in "fiu")


def real(value, name: str, *, minimum=None, maximum=None, strict_minimum: bool = True,
         allow_inf: bool = False) -> float:
    """A real scalar as ``float``; finite unless ``allow_inf``; ``> minimum``
    (or ``>=`` with ``strict_minimum=False``) and ``< maximum`` when given."""
    if not _is_real_number(value):
        raise ValueError(f"{name} must be a real number, got {name}={value!r}")
    v = float(value)
    if v != v or (not allow_inf and not np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {name}={v!r}")
    if minimum is not None and (v <= minimum if strict_minimum else v < minimum):
        rule = ">" if strict_minimum else ">="
        raise ValueError(f"{name} must be {rule} {minimum:g}, got {name}={v!r}")
    if maximum is not None and v >= maximum:
        raise ValueError(f"{name} must be < {maximum:g}, got {name}={v!r}")
    return v


def integer(value, name: str, *, minimum=None, maximum=None) -> int:
    """An integer (Python or NumPy, not bool, not float) within [minimum, maximum]."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Integral,)):
        raise ValueError(f"{name} must be an integer, got {name}={value!r}")
    v = int(value)
    if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
        lo = "" if minimum is None else f"{minimum} <= "
        hi = "" if maximum is None else f" <= {maximum}"
        raise ValueError(f"{name} must satisfy {lo}{name}{hi}, got {name}={v}")
    return v


def _first_bad(arr, bad):
    idx = tuple(int(i) for i in np.argwhere(bad)[0])
    return idx, arr[idx].item()


def real_array(value, name: str, *, finite: bool = True, allow_int: bool = True) -> np.ndarray:
    """A real array (any shape) as float64; refuses bool, complex, str, object
    dtypes (and integer dtypes unless ``allow_int``) and non-finite entries."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an array of real numbers, got "
                         f"{type(value).__name__}") from None
    kinds = "fiu" if allow_int else "f"
    if arr.dtype.kind not in kinds:
        what = "real numbers" if allow_int else "floating-point numbers"
        raise ValueError(f"{name} must be an array of {what}, got dtype {arr.dtype}"
                         + (f" ({name}={value!r})" if arr.size <= 4 else ""))
    arr = arr.astype(np.float64)
    if finite and not np.all(np.isfinite(arr)):
        idx, v = _first_bad(arr, ~np.isfinite(arr))
        where = f" at index {idx}" if idx else ""
        raise ValueError(f"{name} has a non-finite value{where}: {v!r}")
    return arr


def float_array(value, name: str, shape=None) -> np.ndarray:
    """A finite float array whose trailing dimensions are ``shape`` (e.g. (N, 3)),
    as float64. Integer, bool and complex arrays are refused."""
    arr = real_array(value, name, allow_int=False)
    if shape is not None:
        k = len(shape)
        if arr.ndim < k or arr.shape[arr.ndim - k:] != tuple(shape):
            want = ", ".join(str(s) for s in shape)
            raise ValueError(f"{name} must have shape (..., {want}), got shape {arr.shape}")
    return arr


def instance(value, cls, name: str):
    """``value`` if it is a ``cls``, else a ValueError naming its type."""
    if not isinstance(value, cls):
        raise ValueError(f"{name} must be an adhesive_shell.{cls.__name__}, "
                         f"got {type(value).__name__}")
    return value


def choice(value, options, name: str):
    """``value`` if it is one of ``options`` (hashable), else a ValueError."""
    try:
        ok = value in options
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"{name} must be one of {tuple(options)}, got {name}={value!r}")
    return value


def writable_directory(path, name: str) -> str:
    """``path`` as a directory that exists (created if missing) and is writable,
    checked before a long computation that will write there."""
    if not isinstance(path, (str, os.PathLike)):
        raise ValueError(f"{name} must be a path, got {name}={path!r}")
    path = os.fspath(path)
    if os.path.exists(path) and not os.path.isdir(path):
        raise ValueError(f"{name} is not a directory: {path!r}")
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as err:
        raise ValueError(f"cannot create {name} {path!r}: {err.strerror}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise ValueError(f"{name} is not writable: {path!r}")
    return path


def readable_file(path, name: str) -> str:
    """``path`` as an existing, readable regular file."""
    if not isinstance(path, (str, os.PathLike)):
        raise ValueError(f"{name} must be a path, got {name}={path!r}")
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"{name} not found (or not a file): {path!r}")
    if not os.access(path, os.R_OK):
        raise ValueError(f"{name} is not readable: {path!r}")
    return path


def positions(value, mesh, scene, name: str = "x0") -> np.ndarray:
    """Bead positions (..., N, 3) for ``mesh`` as a float64 array: a float
    array (not int, bool or complex), finite, and above the substrate when
    ``scene`` has one (``scene.needs_positive_z``). Raises ValueError naming
    the first bad entry."""
    arr = float_array(value, name, (mesh.n_beads, 3))
    if scene.needs_positive_z and np.any(arr[..., 2] <= 0):
        i = tuple(int(k) for k in np.argwhere(arr[..., 2] <= 0)[0])
        raise ValueError(f"bead {i} of {name} is at or below the substrate: "
                         f"z={arr[i + (2,)].item()!r} (need z > 0)")
    return arr


def single_params(params, who: str) -> None:
    """``params`` is a :class:`~adhesive_shell.energy.Params` with scalar
    leaves (one shell), in range where concrete (tracers, under grad or vmap,
    pass through); ``who`` names the caller in the message."""
    import jax

    from .energy import Params  # energy imports this module

    instance(params, Params, "params").validate()
    if any(np.ndim(leaf) != 0 for leaf in jax.tree_util.tree_leaves(params)):
        raise ValueError(f"{who} takes one shell: params leaves must be scalars, got "
                         f"shapes {[np.shape(v) for v in jax.tree_util.tree_leaves(params)]}; "
                         "use jax.vmap for a batch")
