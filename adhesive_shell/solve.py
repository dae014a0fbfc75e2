"""Relax a shell: minimize the scene's total energy over all 3N bead coordinates.

Contract
--------
``relax(params, mesh, ...)`` returns a :class:`Relaxation`. ``params`` is a
:class:`~adhesive_shell.energy.Params` of any batch shape: a scalar pytree
relaxes one shell, a batch of shape ``B`` relaxes ``prod(B)`` shells in one
jitted, vmapped call, and every output gains the leading shape ``B``. Every
result says whether it converged (max |grad E| <= tol), after how many
iterations and gradient evaluations, and why not when it did not.

Bad input (constants out of range, a start of the wrong shape, beads at or
below the substrate, an unknown solver, a ``max_batch`` that is not a positive
integer) raises ValueError naming the value before anything is compiled.

Memory: a batch too large for the memory available runs in chunks (of at most
``max_batch`` members when given), results in order, each member's the same
to round-off as in one call (a vmapped batch of another size: E_tot to
~1e-10); a batch of which not even one member fits raises MemoryError with
XLA's estimate and the memory available, before it runs
(:func:`memory_estimate`, :mod:`~adhesive_shell.memory`; ``relax``'s
docstring, "Splitting").

Start (docs/model.md): the undeformed sphere plus a seeded Gaussian
perturbation of every coordinate, standard deviation ``perturbation`` (default
1e-3 sigma, one hundredth of a spring), then shifted so that its lowest bead
sits at the well minimum ``z = 2^(2/9) sigma``. The same seed gives the same
start for every parameter point, so curves over a grid are smooth, not noisy.

Zero modes: E_tot is invariant under x/y translation and rotation about z; the
gradient has no component along them, so neither solver moves along them and
nothing needs pinning here (implicit differentiation handles them separately).

Defaults: L-BFGS (m = 5) preconditioned by the springs' Laplacian
(``precondition="auto"``, :mod:`~adhesive_shell.precondition`; ``"none"`` for
plain L-BFGS), ``tol = 1e-6`` eps/sigma in float64 and ``1e-2`` in float32,
where round-off puts a floor under max |grad E| (benchmarks/results/solvers.md;
the preconditioner's measurement: docs/guide/speed-accuracy.md, "Defaults, and why").
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import checks, memory
from .energy import PAPER_SCENE, WELL_HEIGHT, Params, Scene
from .mesh import Mesh, icosphere
from .optim import STATUS_MESSAGES, SolverConfig, Status, minimise
from .precondition import laplacian_preconditioner, resolved_degree

__all__ = ["Relaxation", "relax", "relax_one", "relax_batch", "initial_positions",
           "default_tol", "resolve_dtype", "solver_config", "shape_at", "memory_estimate",
           "DEFAULT_PERTURBATION", "ROUND_ITERATIONS"]

DEFAULT_PERTURBATION = 1e-3
_DEFAULT_TOL = {"float64": 1e-6, "float32": 1e-2}


_WARNED_FLOAT32 = []


def resolve_dtype(dtype=None) -> np.dtype:
    """The float dtype to compute in: float64 when JAX allows it, unless asked.

    With ``dtype=None`` and 64-bit JAX off (JAX's default), that is float32,
    with its looser default tolerance, while the command line computes in
    float64: the first time that happens in a process a ``UserWarning``
    says so and how to get float64 (``jax.config.update("jax_enable_x64",
    True)`` before any computation); ``dtype="float32"`` asks for float32
    without the warning."""
    x64 = bool(jax.config.read("jax_enable_x64"))
    if dtype is None:
        if not x64 and not _WARNED_FLOAT32:
            import warnings

            _WARNED_FLOAT32.append(True)
            warnings.warn("adhesive_shell computes in float32 because 64-bit JAX is off; for "
                          "float64 (what the command line and the documented results use) "
                          "call jax.config.update('jax_enable_x64', True) before any "
                          "computation, or pass dtype='float32' to silence this warning",
                          UserWarning, stacklevel=3)
        return np.dtype(np.float64 if x64 else np.float32)
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise ValueError(f"dtype must be 'float32' or 'float64', got dtype={dtype!r}") from None
    if dt not in (np.float32, np.float64):
        raise ValueError(f"dtype must be 'float32' or 'float64', got dtype={dtype!r}")
    if dt == np.float64 and not x64:
        raise ValueError("dtype='float64' needs 64-bit JAX: call "
                         "jax.config.update('jax_enable_x64', True) first, or pass "
                         "dtype='float32'")
    return dt


def default_tol(dtype) -> float:
    """Default convergence tolerance on max |grad E| (eps/sigma) for a dtype:
    1e-6 for float64, 1e-2 for float32 (its round-off floor)."""
    try:
        name = np.dtype(dtype).name
    except TypeError:
        name = None
    if name not in _DEFAULT_TOL:
        raise ValueError(f"dtype must be 'float32' or 'float64', got dtype={dtype!r}")
    return _DEFAULT_TOL[name]


def solver_config(dtype, solver: str = "lbfgs", tol: float | None = None,
                  max_iterations: int = 20000, **solver_options) -> SolverConfig:
    """The validated :class:`SolverConfig` every relaxation entry point uses:
    ``tol`` defaults to :func:`default_tol` of ``dtype``. Raises ValueError
    naming a bad or unknown setting."""
    known = {f.name for f in dataclasses.fields(SolverConfig)} - {"solver", "tol",
                                                                   "max_iterations"}
    unknown = sorted(set(solver_options) - known)
    if unknown:
        raise ValueError(f"unknown solver option(s) {unknown}; known: {sorted(known)}")
    return SolverConfig(solver=solver, tol=default_tol(dtype) if tol is None else tol,
                        max_iterations=max_iterations, **solver_options)


def initial_positions(mesh: Mesh, seed: int = 0, perturbation: float = DEFAULT_PERTURBATION,
                      sigma: float = 1.0) -> np.ndarray:
    """The documented start: perturbed sphere with its lowest bead at 2^(2/9) sigma.

    Args:
      mesh: the shell; seed: integer >= 0; perturbation: standard deviation
        of the Gaussian perturbation (sigma units, finite, >= 0); sigma: the
        adhesion length (> 0), which sets the well height.

    Returns an (N, 3) float64 NumPy array.
    """
    checks.instance(mesh, Mesh, "mesh")
    seed = checks.integer(seed, "seed", minimum=0)
    perturbation = checks.real(perturbation, "perturbation", minimum=0, strict_minimum=False)
    sigma = checks.real(sigma, "sigma", minimum=0)
    x = np.asarray(mesh.rest_positions, dtype=np.float64)
    x = x + perturbation * np.random.default_rng(seed).standard_normal(x.shape)
    x[:, 2] += WELL_HEIGHT * sigma - x[:, 2].min()
    return x


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Relaxation:
    """A relaxed shell (or a batch of them: every field gains the batch shape).

    Attributes:
      positions: (..., N, 3) relaxed bead positions, sigma units.
      energies: dict term name -> (...) energy, eps units (paper scene: E_s, E_b, W).
      E_tot: (...) total energy.
      converged: (...) bool, max |grad E| <= tol.
      status: (...) int, an :class:`~adhesive_shell.optim.Status` code.
      iterations: (...) int, solver iterations (line searches).
      n_evals: (...) int, energy+gradient evaluations.
      max_grad: (...) final max_i |dE/dx_i|, eps/sigma units.
      params: the :class:`Params` that were relaxed.
    """

    positions: Any
    energies: dict
    E_tot: Any
    converged: Any
    status: Any
    iterations: Any
    n_evals: Any
    max_grad: Any
    params: Any

    def __getattr__(self, name):
        energies = self.__dict__.get("energies", {})
        if name in energies:
            return energies[name]
        raise AttributeError(name)

    @property
    def message(self):
        """Readable status (a string, or an array of strings for a batch)."""
        codes = np.asarray(self.status)
        text = np.vectorize(lambda c: STATUS_MESSAGES[Status(int(c))], otypes=[object])(codes)
        return str(text) if codes.ndim == 0 else text

    def __getitem__(self, index) -> "Relaxation":
        """One member (or a sub-batch) of a batched relaxation."""
        return jax.tree_util.tree_map(lambda a: a[index], self)


def shape_at(positions, mesh: Mesh, scene: Scene, name: str = "positions"):
    """One shape (N, 3), checked as :func:`~adhesive_shell.checks.positions`,
    as a JAX array in its own dtype when that is float32/float64 (else the
    default dtype); the input of the analyses at a given shape (sensitivity,
    lowest_modes)."""
    floating = getattr(positions, "dtype", None) in (np.float32, np.float64)
    dt = resolve_dtype(positions.dtype if floating else None)
    arr = checks.positions(positions, mesh, scene, name)
    if arr.shape != (mesh.n_beads, 3):
        raise ValueError(f"{name} must have shape ({mesh.n_beads}, 3), got {arr.shape}")
    return jnp.asarray(arr, dt)


def _flat_value_and_grad(mesh: Mesh, scene: Scene):
    """The function the solver minimises: (flat (3N,) positions, params) ->
    (E, grad E), E = +inf where the scene calls the shell infeasible (or E is
    not finite)."""
    n = mesh.n_beads

    def value_and_grad(flat, p):
        x = flat.reshape(n, 3)
        e, g = scene.value_and_grad(x, p, mesh)
        ok = jnp.isfinite(e) & scene.feasible(x, p, mesh)
        return jnp.where(ok, e, jnp.inf), g.reshape(-1)

    return value_and_grad


def relax_one(p: Params, x_start, mesh: Mesh, scene: Scene, config: SolverConfig) -> Relaxation:
    """One shell, traceable (no checks): the body of every relaxation in the
    package (batched by vmap, differentiated in :mod:`~adhesive_shell.implicit`).

    Args:
      p: :class:`Params` with scalar leaves; x_start: (N, 3) start, sigma.
      mesh, scene: the shell and its energy terms (static); config: a
        :class:`~adhesive_shell.optim.SolverConfig` (static).

    Returns:
      :class:`Relaxation` with scalar fields.
    """
    fn, precondition = _problem(mesh, scene, config, x_start.dtype)
    out = minimise(fn, x_start.reshape(-1), p, config=config, precondition=precondition)
    return _relaxation(p, out, mesh, scene)


def _problem(mesh: Mesh, scene: Scene, config: SolverConfig, dtype):
    """What :func:`~adhesive_shell.optim.minimise` is given for one shell:
    ``(fn, precondition)``, fn(flat (3N,) positions, params) -> (E, grad E)
    and the preconditioner the config asks for (None for none)."""
    precondition = None
    degree = config.precondition_degree
    if config.precondition == "auto":
        degree = resolved_degree(mesh, degree) if config.solver == "lbfgs" else None
    if config.precondition == "laplacian" or (config.precondition == "auto" and degree):
        precondition = laplacian_preconditioner(mesh, degree, config.precondition_shift, dtype)
    return _flat_value_and_grad(mesh, scene), precondition


def _relaxation(p: Params, out, mesh: Mesh, scene: Scene) -> Relaxation:
    """The :class:`Relaxation` of one shell from the solver's
    :class:`~adhesive_shell.optim.OptimiseResult` ``out`` (traceable)."""
    x = out.x.reshape(mesh.n_beads, 3)
    energies = scene.components(x, p, mesh)
    # Only a start the solver refused (status NONFINITE) can carry non-finite
    # numbers (accepted iterates are finite); report those as +inf, never NaN.
    energies = {k: _nan_to_inf(v) for k, v in energies.items()}
    return Relaxation(positions=x, energies=energies,
                      E_tot=_nan_to_inf(sum(energies.values())),
                      converged=out.status == int(Status.CONVERGED),
                      status=out.status, iterations=out.iterations,
                      n_evals=out.n_evals, max_grad=_nan_to_inf(out.max_grad), params=p)


def _nan_to_inf(v):
    return jnp.where(jnp.isnan(v), jnp.inf, v)


@functools.partial(jax.jit, static_argnames=("mesh", "scene", "config", "vmapped"))
def relax_batch(params: Params, x0, mesh: Mesh, scene: Scene, config: SolverConfig,
                vmapped: bool = False) -> Relaxation:
    """:func:`relax_one` vmapped and jitted (no checks): ``params`` a batch of
    shape (B,), ``x0`` (B, N, 3) in sigma; ``mesh``, ``scene`` and ``config``
    static. Returns a :class:`Relaxation` with batch shape (B,).

    A batch of one shell is relaxed by :func:`relax_one` called directly and
    given the batch axis after: the same iterates as under ``jax.vmap``, whose
    batched form of a batch of one takes 1.26-1.47x the CPU time (1.05-1.16x
    the wall time) on XLA:CPU at N = 812 (``python benchmarks/single.py``,
    benchmarks/results/RESULTS.md, "One shell per call"). ``vmapped=True``
    keeps the vmapped program at B = 1 (the memory estimate's line through
    B = 1 and 2 is of that program)."""
    return _map_batch(lambda p, x: relax_one(p, x, mesh, scene, config), params, x0,
                      vmapped=vmapped)


def _map_batch(fn, *args, vmapped=False):
    """``fn`` over the leading batch axis of ``args`` (pytrees): ``jax.vmap``,
    or for a batch of one (unless ``vmapped``) ``fn`` called on the one member
    and its outputs given the batch axis back. The same arithmetic as the
    vmapped program, which XLA:CPU runs dearer at batch one (:func:`relax_batch`;
    the minimum check, ``stability._check``)."""
    if jax.tree_util.tree_leaves(args)[0].shape[0] == 1 and not vmapped:
        one = fn(*jax.tree_util.tree_map(lambda a: a[0], args))
        return jax.tree_util.tree_map(lambda a: a[None], one)
    return jax.vmap(fn)(*args)


def relax(params: Params, mesh: Mesh | None = None, *, scene: Scene = PAPER_SCENE,
          x0=None, seed: int = 0, perturbation: float = DEFAULT_PERTURBATION,
          solver: str = "lbfgs", tol: float | None = None, max_iterations: int = 20000,
          dtype=None, max_batch: int | None = None, **solver_options) -> Relaxation:
    """Relax one shell, or a batch of them in one vmapped call (or in chunks,
    when the batch does not fit in memory).

    Args:
      params: :class:`Params` (scalars, or arrays of a common batch shape B).
      mesh: the shell; default ``icosphere(9, 0.75)``, the paper's.
      scene: the energy terms (default: the paper's, stretching + bending + adhesion).
      x0: start, (N, 3) or (*B, N, 3); default :func:`initial_positions` with ``seed``.
      seed, perturbation: the default start's random perturbation.
      solver: "lbfgs" (default) or "cg".
      tol: convergence tolerance on max |grad E| (eps/sigma); default
        :func:`default_tol` of the dtype.
      max_iterations: iteration limit.
      dtype: "float64" (default when x64 is on) or "float32".
      max_batch: at most this many shells per vmapped call (a positive
        integer; default None: as many as fit, below).
      **solver_options: further :class:`~adhesive_shell.optim.SolverConfig` fields.

    Returns:
      :class:`Relaxation` with every field of batch shape B.

    Splitting: a batch of more than
    :data:`~adhesive_shell.memory.ESTIMATE_MIN_BATCH` (64) shells per call is
    first estimated (:func:`memory_estimate`: XLA's plan of the compiled
    program at batch sizes 1 and 2, a fixed part plus a per-shell slope;
    compiled once per mesh, scene, solver settings and dtype, then cached:
    about 20 s at N = 812 on a 2-core CPU, benchmarks/results/RESULTS.md,
    "Memory").
    When its estimated peak exceeds
    :data:`~adhesive_shell.memory.MEMORY_FRACTION` (half) of the memory
    available (:func:`~adhesive_shell.memory.available_bytes`: the device's
    free memory on an accelerator, MemAvailable on a CPU), the batch runs in
    chunks of the largest power of two that fits; ``max_batch`` caps the
    chunk explicitly (and a batch of at most 64 per call is never
    estimated). Chunks run one after another and their results are
    concatenated in the order of ``params``; the last chunk is padded with
    copies of its last shell, so that every chunk runs the same compiled
    program. Each shell's relaxation is its own, so the result means the
    same as one call: a vmapped batch of another size agrees to round-off
    (E_tot to ~1e-10), not bit for bit (:mod:`adhesive_shell.optim`). When
    not even one shell fits, MemoryError says the estimate and what is
    available, before anything runs. Where the backend gives no memory
    analysis, only ``max_batch`` splits.

    Example:
      >>> import jax; jax.config.update("jax_enable_x64", True)
      >>> r = relax(Params.create(C_s=150.0, C_b=9.0))
      >>> bool(r.converged), float(r.E_tot)  # doctest: +SKIP
    """
    checks.instance(params, Params, "params").validate()
    if max_batch is not None:
        max_batch = checks.integer(max_batch, "max_batch", minimum=1)
    dt = resolve_dtype(dtype)
    mesh = checks.instance(icosphere(9, 0.75) if mesh is None else mesh, Mesh, "mesh")
    checks.instance(scene, Scene, "scene")
    config = solver_config(dt, solver, tol, max_iterations, **solver_options)
    batch = np.shape(params.C_s)
    for leaf in (params.C_b, params.eps, params.sigma):
        if np.shape(leaf) != batch:
            raise ValueError("all Params leaves must have one shape; use Params.create, got "
                             f"{[np.shape(v) for v in (params.C_s, params.C_b, params.eps, params.sigma)]}")
    for name, leaf in params.extra.items():
        if np.shape(leaf)[:len(batch)] != batch:
            raise ValueError(f"Params extra {name!r} has shape {np.shape(leaf)}, which does not "
                             f"start with the batch shape {batch}")
    scene.validate(params)
    size = math.prod(batch)
    if x0 is None:
        sig = np.broadcast_to(np.asarray(params.sigma, dtype=np.float64), batch).reshape(-1)
        base = initial_positions(mesh, seed, perturbation, sigma=1.0)
        # Shift the same perturbed sphere to each member's well height.
        starts = np.repeat(base[None], size, axis=0)
        starts[..., 2] += (WELL_HEIGHT * (sig - 1.0))[:, None]
    else:
        arr = checks.positions(x0, mesh, scene)
        if arr.shape[:-2] not in ((), batch):
            raise ValueError(f"x0 batch shape {arr.shape[:-2]} does not match the "
                             f"params batch shape {batch}")
        starts = np.broadcast_to(arr, batch + arr.shape[-2:]).reshape(size, mesh.n_beads, 3)
    # Every check above is NumPy; the first JAX operation is here.
    flat_params = jax.tree_util.tree_map(
        lambda a: jnp.asarray(a).reshape((size,) + np.shape(a)[len(batch):]),
        params).astype(dt)
    scene.check_start(starts, flat_params)
    chunk = size if max_batch is None else min(size, max_batch)
    if chunk > memory.ESTIMATE_MIN_BATCH:
        estimate = _estimate(flat_params, starts[0], mesh, scene, config, dt)
        chunk = memory.chunk_size(size, estimate, memory.available_bytes(), max_batch,
                                  what=f"relax of {size} shells of {mesh.n_beads} beads "
                                       f"in {dt.name}")
    out = _relax_chunks(flat_params, starts, mesh, scene, config, dt, chunk)
    return jax.tree_util.tree_map(lambda a: a.reshape(batch + a.shape[1:]), out)


def _relax_flat(flat_params, starts, mesh, scene, config, dt):
    """One vmapped relaxation of a flat batch (B,) from NumPy ``starts`` (B, N, 3)."""
    if scene.rebuilds:
        return _relax_rebuilding(flat_params, starts, mesh, scene, config, dt)
    return relax_batch(flat_params, jnp.asarray(starts, dt), mesh.astype(dt), scene, config)


def _relax_chunks(flat_params, starts, mesh, scene, config, dt, chunk):
    """:func:`_relax_flat` in chunks of ``chunk`` members, concatenated in
    order (one call when the batch fits in one chunk). The last chunk is
    padded with copies of its last member, so every chunk is the same
    compiled program; the chunks' results are gathered on the host, which
    frees the device between chunks."""
    size = starts.shape[0]
    if chunk >= size:
        return _relax_flat(flat_params, starts, mesh, scene, config, dt)
    host_params = jax.tree_util.tree_map(np.asarray, flat_params)
    pieces = []
    for lo in range(0, size, chunk):
        count = min(chunk, size - lo)
        index = np.minimum(np.arange(lo, lo + chunk), size - 1)
        part = _relax_flat(jax.tree_util.tree_map(lambda a: jnp.asarray(a[index]), host_params),
                           starts[index], mesh, scene, config, dt)
        pieces.append(jax.tree_util.tree_map(lambda a: np.asarray(a)[:count], part))
    return jax.tree_util.tree_map(lambda *a: jnp.asarray(np.concatenate(a)), *pieces)


def _member_spec(flat_params, start, mesh: Mesh, scene: Scene, dt):
    """One member's params as abstract arrays, flattened and hashable:
    ``(treedef, ((shape, dtype name), ...))``; a rebuilding scene's
    neighbour list with the capacity built at ``start`` (N, 3) (lists grow
    in later rounds; the estimate takes the first)."""
    member = jax.tree_util.tree_map(
        lambda a: jax.ShapeDtypeStruct(np.shape(a)[1:], np.dtype(a.dtype)), flat_params)
    for t in scene.rebuilds:
        _, cap = t.build(np.asarray(start, dtype=np.float64), mesh)
        member = member.with_extra(sa_pairs=jax.ShapeDtypeStruct((cap, 2), np.dtype(np.int32)),
                                   sa_reference=jax.ShapeDtypeStruct((mesh.n_beads, 3), dt))
    leaves, treedef = jax.tree_util.tree_flatten(member)
    return treedef, tuple((tuple(a.shape), np.dtype(a.dtype).name) for a in leaves)


@functools.lru_cache(maxsize=64)
def _memory_line(mesh: Mesh, scene: Scene, config: SolverConfig, dtype: str, treedef,
                 leaves: tuple):
    """:func:`~adhesive_shell.memory.fit_line` of :func:`relax_batch` for
    members of the given abstract params (cached: two compilations)."""
    dt = np.dtype(dtype)
    m = mesh.astype(dt)

    def lower(b):
        params = jax.tree_util.tree_unflatten(
            treedef, [jax.ShapeDtypeStruct((b,) + shape, np.dtype(d)) for shape, d in leaves])
        x = jax.ShapeDtypeStruct((b, mesh.n_beads, 3), dt)
        return relax_batch.lower(params, x, m, scene, config, vmapped=True)

    return memory.fit_line(lower)


def _estimate(flat_params, start, mesh, scene, config, dt):
    """The cached :class:`~adhesive_shell.memory.MemoryEstimate` of
    :func:`relax_batch` on members like ``flat_params``'s (a rebuilding
    scene: of one round's program, the one that runs)."""
    if scene.rebuilds:
        config = dataclasses.replace(config, max_iterations=min(ROUND_ITERATIONS,
                                                                config.max_iterations))
    return _memory_line(mesh, scene, config, np.dtype(dt).name,
                        *_member_spec(flat_params, start, mesh, scene, dt))


def memory_estimate(params: Params | None = None, mesh: Mesh | None = None, *,
                    scene: Scene = PAPER_SCENE, dtype=None, solver: str = "lbfgs",
                    tol: float | None = None, max_iterations: int = 20000,
                    **solver_options) -> memory.MemoryEstimate | None:
    """XLA's estimate of the peak memory of :func:`relax`'s vmapped call on a
    batch of shells like ``params``'s (arguments + outputs + temporaries of
    the compiled program, from ``Compiled.memory_analysis()`` at batch sizes
    1 and 2): ``memory_estimate(...).peak(B)`` bytes for B shells.

    Args:
      params: a :class:`Params` whose members the batch has (only their
        shapes matter, the batch shape does not; default one paper shell);
        mesh, scene, dtype, solver, tol, max_iterations, **solver_options:
        as :func:`relax`.

    Returns:
      :class:`~adhesive_shell.memory.MemoryEstimate`, or None where the
      backend gives no memory analysis. Cached per mesh, scene, solver
      settings, dtype and member shapes (the first call compiles two
      programs: seconds at N = 812).
    """
    params = Params.create(150.0, 9.0) if params is None else params
    checks.instance(params, Params, "params").validate()
    dt = resolve_dtype(dtype)
    mesh = checks.instance(icosphere(9, 0.75) if mesh is None else mesh, Mesh, "mesh")
    checks.instance(scene, Scene, "scene")
    config = solver_config(dt, solver, tol, max_iterations, **solver_options)
    batch = np.shape(params.C_s)
    flat = jax.tree_util.tree_map(
        lambda a: np.asarray(a).reshape((math.prod(batch),) + np.shape(a)[len(batch):])[:1],
        params)
    flat = jax.tree_util.tree_map(
        lambda a: a if np.issubdtype(a.dtype, np.integer) else a.astype(dt), flat)
    return _estimate(flat, initial_positions(mesh), mesh, scene, config, dt)


#: Solver iterations per neighbour-list round of a self-avoiding relaxation.
ROUND_ITERATIONS = 500


def _relax_rebuilding(flat_params, starts, mesh, scene, config, dt):
    """Relax a batch whose scene has neighbour lists (SelfAvoidance).

    Each round builds every member's list at its current positions (outside
    jit) and runs at most ROUND_ITERATIONS solver iterations with the feasible
    set limited to half a skin of motion (so the list stays complete), then
    goes on from the reached positions with a fresh list. Rounds are short
    because a member that wants to move further crawls along the skin
    boundary; a fixed round length keeps one compilation. A member is done when
    it converged, or when a round stopped it for another reason than the round
    length without it having moved a quarter skin (its status says why), or
    when its iterations reach ``config.max_iterations`` (status: iteration
    limit). Iterations and evaluations add up over the rounds.
    """
    m = mesh.astype(dt)
    x = np.asarray(starts, dtype=np.float64)
    size = x.shape[0]
    active = np.ones(size, dtype=bool)
    total_it = np.zeros(size, dtype=np.int64)
    total_ev = np.zeros(size, dtype=np.int64)
    capacity = {t.name: 0 for t in scene.rebuilds}
    result = None
    round_config = dataclasses.replace(config, max_iterations=min(ROUND_ITERATIONS,
                                                                  config.max_iterations))
    while True:
        extra = {}
        for t in scene.rebuilds:
            built = [t.build(x[b], mesh, capacity[t.name]) for b in range(size)]
            capacity[t.name] = max(c for _, c in built)
            pairs = np.stack([np.pad(p, ((0, capacity[t.name] - len(p)), (0, 0)))
                              for p, _ in built])
            extra.update(sa_pairs=jnp.asarray(pairs, jnp.int32), sa_reference=jnp.asarray(x, dt))
        out = relax_batch(flat_params.with_extra(**extra), jnp.asarray(x, dt), m, scene,
                          round_config)
        out = dataclasses.replace(out, params=flat_params)  # lists differ in capacity
        new_x = np.asarray(out.positions, dtype=np.float64)
        moved = np.sqrt(np.max(np.sum((new_x - x) ** 2, axis=-1), axis=-1))
        skin = min(t.skin for t in scene.rebuilds) * mesh.mean_spring_length
        total_it += np.where(active, np.asarray(out.iterations), 0)
        total_ev += np.where(active, np.asarray(out.n_evals), 0)
        keep = ~active
        if result is None:
            result = out
        else:
            result = jax.tree_util.tree_map(
                lambda old, new: jnp.where(keep.reshape((-1,) + (1,) * (new.ndim - 1)), old, new),
                result, out)
        x = np.where(active[:, None, None], new_x, x)
        status = np.asarray(out.status)
        active &= (~np.asarray(out.converged)
                   & ((status == int(Status.MAX_ITERATIONS)) | (moved > 0.25 * skin))
                   & (total_it < config.max_iterations))
        if not active.any():
            break
    return dataclasses.replace(result, iterations=jnp.asarray(total_it),
                               n_evals=jnp.asarray(total_ev))
