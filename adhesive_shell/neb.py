"""Minimum energy paths and barriers: the climbing-image nudged elastic band.

Contract
--------
``nudged_elastic_band(value_and_grad, images)`` relaxes a chain of M images
(an (M, ...) array of any trailing shape; the first and last are fixed: two
minima of the energy) to a minimum energy path (MEP) of a generic energy
``value_and_grad(x, args) -> (E, dE/dx)`` (pure JAX, x of the trailing
shape). ``minimum_energy_path(params, mesh, x_a, x_b)`` does it for the shell:
images (M, N, 3) between two equilibria of E_tot at ``params`` (e.g. the disc
and the ring of a coexistence region), with the scene's hand-written gradient
(``Scene.value_and_grad``, vmapped over the images), the three zero modes
removed and every bead kept above the substrate. Both return a :class:`Band`:
the images, their energies, the climbing image (the transition state's
estimate: a first-order saddle point when converged), the barriers
``E[climbing] - E[0]`` and ``E[climbing] - E[-1]`` (energy units: eps for the
shell), how far from converged it is and why it stopped.

Method (Henkelman, Uberuaga and Jonsson, J. Chem. Phys. 113, 9901 (2000);
tangent of Henkelman and Jonsson, ibid. 9978). At an interior image i with
neighbours i-1, i+1 the tangent tau_i is the unit vector towards the higher
neighbour, ``x[i+1] - x[i]`` if E[i+1] > E[i] > E[i-1], ``x[i] - x[i-1]`` if
E[i+1] < E[i] < E[i-1], and at an extremum of E along the band the mix
``dV_max (x[i+1]-x[i]) + dV_min (x[i]-x[i-1])`` (the weights swapped when
E[i-1] > E[i+1]), dV_max/min the larger/smaller of |E[i+-1] - E[i]|. The
force on the image is

    F_i = -(grad E_i - (grad E_i . tau_i) tau_i)
          + k (|x[i+1] - x[i]| - |x[i] - x[i-1]|) tau_i

(the true force perpendicular to the band, the springs' only along it; with
``spring=(k_min, k_max)`` the spring term is ``(k_{i,i+1} |x[i+1] - x[i]| -
k_{i-1,i} |x[i] - x[i-1]|) tau_i`` with energy-weighted constants that
gather images near the barrier, ibid.), and
on the climbing image ``-grad E + 2 (grad E . tau) tau`` (no spring: it climbs
along the band and descends across it, to the saddle point). The band is an
MEP where every perpendicular force vanishes. Climbing is switched on once the
largest perpendicular force component is below ``climb_tol`` (the band has
roughly relaxed), on the highest interior image at that moment, which then
stays the climbing one. Converged: max |component| of the perpendicular
forces and of the climbing force <= ``tol`` (with ``climb=False`` the
perpendicular ones only). An interior local minimum of the converged band's
energies is an intermediate minimum: it is reported in ``message`` and
``local_minima``; the climbing image then finds the higher of the two
saddles only.

Optimiser: FIRE (Bitzek et al., PRL 97, 170201 (2006)) on all images at once:
velocity Verlet-like steps ``v += dt F; x += dt v`` with the velocity mixed
towards F while the power F.v is positive, dt grown by 1.1 (up to dt_max)
after 5 such steps, and v zeroed, dt halved when F.v < 0. No coordinate moves
more than ``max_move`` in a step. A step that makes an image's energy or
gradient non-finite or violates ``feasible`` (for the shell: a bead at or
below z = 0, the 12-3 wall) is not taken: v is zeroed and dt halved, so every
accepted band is finite and feasible. dt_max defaults to 1/sqrt(lambda) with
lambda the larger of the stiffest curvature (30 power iterations on the
Hessian-vector product at every image) and 4k (the springs). Why FIRE and not
L-BFGS: the NEB force is not the gradient of any function, so L-BFGS can only
be used without a line search (a capped quasi-Newton step), which needs its
own safeguards against the stiff-soft spread of curvatures here (springs 1e5
times stiffer than the transition's soft mode); FIRE needs none and its
iteration count is measured in studies/mep/report.md.

Zero modes (the shell): E_tot is invariant under x/y translation and rotation
about z. The gradient has no component along them, but the difference of two
images can, so each image's tangent and force are projected on the
complement of its three modes (:func:`~adhesive_shell.implicit.zero_modes`):
the band does not drift, and a rigid offset between neighbours leaves no
spurious perpendicular force (without the tangent's projection, the
projected spring force balanced a perpendicular force of 2e-7 in the tests);
``minimum_energy_path`` first moves x_b rigidly (rotation about z, shift in
x/y) to the best match of x_a (``align``), so that no rigid motion lengthens
the path, after relabelling it by the mesh's rotations and mirroring it
(``relabel``, :func:`match_labels`), so that no relabelling does: two runs can
end in the same shape with different beads at the bottom, and a band between
them bead by bead rolls the shell over (measured: bead-by-bead RMS 0.69 sigma
between two minima 0.013 sigma apart, a band barrier of 0.29 eps over an
index-2 point; studies/mep_critical/report.md).

Resolution: the climbing image's tangent comes from its neighbours, so the
band must resolve the barrier. Measured at C_s = 300, C_b = 4.1978 (near the
disc's fold, the saddle ~0.07 sigma from the disc along the path): with 12
images (spacing ~0.07 sigma) the climbing image, next to the fixed disc, did
not settle in 10000 steps; 24 converge in ~700 steps. Between
the disc and the deep ring (a narrow barrier next to a long descent) equal
springs leave the barrier with 2 sigma between images; energy-weighted springs
(1 to 10) and a climbing image switched on only at climb_tol = 0.01 (not the
default 10 tol = 0.03, which let the climbing image destabilise the band at
C_b = 4.7) converge there (studies/mep/report.md). At the transition itself
(C_b* = 4.97) only a band continued from a converged one at nearby C_b
(``via=band.images[1:-1]``) and moved along the preconditioned force
(``precondition="laplacian"``) converged (studies/mep_continuation/report.md).
A band that does not converge says so in ``message``: check ``converged``.

Example (Mueller-Brown surface, tests/test_neb.py):
  >>> band = nudged_elastic_band(mb, np.linspace(a, b, 15), spring=10.0)  # doctest: +SKIP
  >>> band.images[band.climbing], band.barrier_forward  # doctest: +SKIP
  >>> path = minimum_energy_path(params, mesh, disc, ring, n_images=14)  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from . import checks
from .energy import PAPER_SCENE, Params, Scene
from .implicit import zero_modes
from .mesh import Mesh, symmetries
from .optim import FIRE_ALPHA0, Status, fire_refuse, fire_step

__all__ = ["Band", "nudged_elastic_band", "minimum_energy_path", "match_labels"]



@dataclasses.dataclass(frozen=True)
class Band:
    """A relaxed elastic band (M images). Energies in the energy's units (eps
    for the shell), positions in its length units (sigma).

    Attributes:
      images: (M, ...) from the first end to the last; energies: (M,) E per image.
      climbing: index of the climbing image (-1 if climbing never started).
      barrier_forward, barrier_backward: E[climbing] - E[0] and - E[-1]
        (with no climbing image, or one below the highest image: of the
        highest interior image); NaN only when the band is not finite.
      converged: max force <= tol with the climbing image on (or climb=False).
      iterations: FIRE steps taken; rejected: of them, steps refused (infeasible
        or non-finite).
      max_force: max |component| of the perpendicular forces and the climbing
        force (energy per length); perpendicular: (M,) per image (0 at the ends).
      path_length: (M,) cumulative Euclidean distance along the band from image 0.
      local_minima: interior images lower than both neighbours (an intermediate
        minimum on the path).
      saddle_eigenvalues: the lowest Hessian eigenvalues at the climbing image
        (eps/sigma^2), where computed (``minimum_energy_path(check_saddle=True)``),
        else None.
      end_max_grad: (2,) max |grad E| at the two ends (they should be equilibria).
      message: why it stopped, in words.
      status: a :class:`~adhesive_shell.optim.Status` code: CONVERGED,
        MAX_ITERATIONS, NONFINITE (energies or forces not finite),
        INFEASIBLE_STEPS (FIRE's step collapsed: every step refused) or
        WRONG_STATIONARY_POINT (the climbing image rests below the highest).
    """

    images: np.ndarray
    energies: np.ndarray
    climbing: int
    barrier_forward: float
    barrier_backward: float
    converged: bool
    iterations: int
    rejected: int
    max_force: float
    perpendicular: np.ndarray
    path_length: np.ndarray
    local_minima: tuple
    end_max_grad: np.ndarray
    message: str
    status: int
    saddle_eigenvalues: np.ndarray | None = None


def _dot(a, b):
    """(M,) inner products of (M, ...) arrays over their trailing axes."""
    return jnp.sum((a * b).reshape(a.shape[0], -1), axis=1)


def _bcast(s, a):
    return s.reshape((-1,) + (1,) * (a.ndim - 1))


def _tangents(x, e):
    """(M, ...) improved tangents (module docstring); zero at the two ends."""
    tp = x[2:] - x[1:-1]
    tm = x[1:-1] - x[:-2]
    ep, e0, em = e[2:], e[1:-1], e[:-2]
    up = (ep > e0) & (e0 > em)
    down = (ep < e0) & (e0 < em)
    dmax = jnp.maximum(jnp.abs(ep - e0), jnp.abs(em - e0))
    dmin = jnp.minimum(jnp.abs(ep - e0), jnp.abs(em - e0))
    wp = jnp.where(ep > em, dmax, dmin)
    wm = jnp.where(ep > em, dmin, dmax)
    wp = jnp.where(up, 1.0, jnp.where(down, 0.0, wp))
    wm = jnp.where(up, 0.0, jnp.where(down, 1.0, wm))
    t = _bcast(wp, tp) * tp + _bcast(wm, tm) * tm
    # Equal energies on both sides (a flat band): the plain bisector.
    t = jnp.where(_bcast(jnp.sqrt(_dot(t, t)) > 0, t), t, tp + tm)
    t = t / _bcast(jnp.sqrt(jnp.maximum(_dot(t, t), 1e-300)), t)
    zero = jnp.zeros_like(x[:1])
    return jnp.concatenate([zero, t, zero])


def _spring_constants(e, k_min, k_max):
    """(M-1,) spring constants between neighbours: energy-weighted (Henkelman,
    Uberuaga and Jonsson 2000), k_max at the band's highest energy falling
    linearly to k_min at the higher end's energy and below it; constant when
    k_min = k_max."""
    top = jnp.maximum(e[1:], e[:-1])
    ref = jnp.maximum(e[0], e[-1])
    emax = jnp.max(e)
    w = jnp.clip((top - ref) / jnp.maximum(emax - ref, 1e-300), 0.0, 1.0)
    return k_min + (k_max - k_min) * w


def _forces(x, e, g, climbing, ci, spring, project):
    """(NEB force (M, ...), perpendicular-or-climbing force (M, ...)) at the band."""
    t = _tangents(x, e)
    if project is not None:
        # The tangent on the complement of the zero modes: images that differ
        # by a rigid motion as well would otherwise leave a perpendicular force
        # that the projected spring force balances.
        t = jax.vmap(project)(t, x)
        t = t / _bcast(jnp.sqrt(jnp.maximum(_dot(t, t), 1e-300)), t)
    gpar = _dot(g, t)
    perp = -(g - _bcast(gpar, t) * t)
    lengths = jnp.sqrt(_dot(x[1:] - x[:-1], x[1:] - x[:-1]))  # (M-1,)
    k = _spring_constants(e, spring[0], spring[1]) * lengths
    stretch = jnp.concatenate([jnp.zeros(1, x.dtype), k[1:] - k[:-1], jnp.zeros(1, x.dtype)])
    force = perp + _bcast(stretch, t) * t
    climb_force = -g + 2.0 * _bcast(gpar, t) * t
    is_ci = climbing & (jnp.arange(x.shape[0], dtype=ci.dtype) == ci)
    force = jnp.where(_bcast(is_ci, force), climb_force, force)
    true = jnp.where(_bcast(is_ci, perp), climb_force, perp)
    if project is not None:
        force = jax.vmap(project)(force, x)
        true = jax.vmap(project)(true, x)
    ends = (jnp.arange(x.shape[0]) == 0) | (jnp.arange(x.shape[0]) == x.shape[0] - 1)
    force = jnp.where(_bcast(ends, force), 0.0, force)
    true = jnp.where(_bcast(ends, true), 0.0, true)
    return force, true


def _max_abs(a):
    return jnp.max(jnp.abs(a).reshape(a.shape[0], -1), axis=1)


@functools.lru_cache(maxsize=32)
def _kernels(value_and_grad: Callable, project, feasible, climb: bool, chunk: int,
             precondition=None):
    """Jitted (start, FIRE chunk, curvature estimate) for one energy; the
    numerical settings are traced arguments (one compilation serves them all).
    ``precondition`` (optional, linear SPD on one image): FIRE moves along
    P F instead of F (the fixed points are the same: P F = 0 iff F = 0)."""

    def evaluate(x, args):
        e, g = jax.vmap(lambda y: value_and_grad(y, args))(x)
        ok = jnp.isfinite(e) & jnp.all(jnp.isfinite(g).reshape(x.shape[0], -1), axis=1)
        if feasible is not None:
            ok = ok & jax.vmap(lambda y: feasible(y, args))(x)
        return e, g, jnp.all(ok)

    def stiffness(x, args):
        """Largest Hessian eigenvalue over the images (power iteration)."""
        def one(y):
            grad = lambda z: value_and_grad(z, args)[1]  # noqa: E731
            v = jnp.cos(jnp.arange(y.size, dtype=y.dtype) * 1.618).reshape(y.shape) + 0.5

            def hvp(u):
                w = jax.jvp(grad, (y,), (u,))[1]
                return w if precondition is None else precondition(w)

            def body(_, v):
                w = hvp(v / jnp.sqrt(jnp.sum(v * v)))
                return jnp.where(jnp.all(jnp.isfinite(w)), w, v)

            v = jax.lax.fori_loop(0, 30, body, v)
            u = v / jnp.sqrt(jnp.sum(v * v))
            # |P H u| / |u|: P H is not symmetric (its eigenvalues are P^1/2 H P^1/2's).
            return jnp.sqrt(jnp.sum(hvp(u) ** 2))
        return jnp.max(jax.vmap(one)(x))

    @jax.jit
    def start(x, args):
        """Energies, gradients, finite-and-feasible, stiffest curvature of a band."""
        e, g, ok = evaluate(x, args)
        return e, g, ok, stiffness(x, args)

    @jax.jit
    def run(state, args, c):
        """FIRE steps until converged, ``c["limit"]`` steps, or ``chunk`` of them."""
        dt_max, limit = c["dt_max"], c["limit"]

        def measures(x, e, g, climbing, ci):
            force, true = _forces(x, e, g, climbing, ci, c["spring"], project)
            per = _max_abs(true)
            return force, per, jnp.max(per)

        def cond(s):
            (x, v, e, g, dt, alpha, npos, climbing, ci, it, rej, k, worst) = s
            done = (worst <= c["tol"]) & (climbing | (not climb))
            return (~done) & (k < chunk) & (it < limit) & (dt > 1e-12 * dt_max)

        def body(s):
            (x, v, e, g, dt, alpha, npos, climbing, ci, it, rej, k, worst) = s
            switch = climb & (~climbing) & (worst <= c["climb_tol"])
            ci = jnp.where(switch, jnp.argmax(e[1:-1]).astype(ci.dtype) + 1, ci)
            climbing = climbing | switch
            v = jnp.where(switch, 0.0, v)
            force, _, _ = measures(x, e, g, climbing, ci)
            if precondition is not None:
                force = jax.vmap(precondition)(force)
                if project is not None:
                    force = jax.vmap(project)(force, x)
            x_new, v, dt, alpha, npos = fire_step(x, v, force, dt, alpha, npos, dt_max,
                                                  c["max_move"])
            e_new, g_new, ok = evaluate(x_new, args)
            x = jnp.where(ok, x_new, x)
            e = jnp.where(ok, e_new, e)
            g = jnp.where(ok, g_new, g)
            v, dt, alpha, npos = fire_refuse(ok, v, dt, alpha, npos)
            _, _, worst = measures(x, e, g, climbing, ci)
            return (x, v, e, g, dt, alpha, npos, climbing, ci, it + 1,
                    rej + (~ok).astype(rej.dtype), k + 1, worst)

        x, v, e, g, dt, alpha, npos, climbing, ci, it, rej = state
        _, _, worst = measures(x, e, g, climbing, ci)
        s = jax.lax.while_loop(cond, body, state + (jnp.asarray(0, jnp.int32), worst))
        x, v, e, g, dt, alpha, npos, climbing, ci, it, rej, _, _ = s
        _, per, worst = measures(x, e, g, climbing, ci)
        return (x, v, e, g, dt, alpha, npos, climbing, ci, it, rej), per, worst

    return start, run


def _check_band(images, spring, tol, max_iterations, climb_tol, max_move, dt_max, chunk):
    arr = checks.float_array(images, "images")
    if arr.ndim < 2:
        raise ValueError(f"images must have shape (M, ...) with M >= 3 images, got shape "
                         f"{arr.shape}")
    if arr.shape[0] < 3:
        raise ValueError(f"images must hold n_images >= 3 images (two ends and one to move), "
                         f"got {arr.shape[0]}")
    if np.ndim(spring) == 1 and np.shape(spring) == (2,):
        k_min = checks.real(spring[0], "spring[0]", minimum=0)
        k_max = checks.real(spring[1], "spring[1]", minimum=0)
        if k_max < k_min:
            raise ValueError(f"spring=(k_min, k_max) needs k_min <= k_max, got spring={spring!r}")
        spring = (k_min, k_max)
    else:
        k = checks.real(spring, "spring", minimum=0)
        spring = (k, k)
    tol = checks.real(tol, "tol", minimum=0)
    max_iterations = checks.integer(max_iterations, "max_iterations", minimum=1)
    climb_tol = 10.0 * tol if climb_tol is None else checks.real(climb_tol, "climb_tol",
                                                                 minimum=0)
    max_move = checks.real(max_move, "max_move", minimum=0)
    if dt_max is not None:
        dt_max = checks.real(dt_max, "dt_max", minimum=0)
    chunk = checks.integer(chunk, "chunk", minimum=1)
    return arr, spring, tol, max_iterations, climb_tol, max_move, dt_max, chunk


def _band(value_and_grad, images, args, *, spring, tol, max_iterations, climb, climb_tol,
          max_move, dt_max, chunk, project, feasible, progress, check_ends=None,
          precondition=None, precondition_scale=1.0):
    """The validated core: FIRE on the band from ``images`` (float64 NumPy).
    ``check_ends(g_first, g_last)``, if given, sees the ends' gradients first.
    ``precondition_scale``: the largest eigenvalue of P (for the springs' dt)."""
    start, run = _kernels(value_and_grad, project, feasible, bool(climb), int(chunk),
                          precondition)
    x = jnp.asarray(images)
    e, g, ok, lam = start(x, args)
    e_np = np.asarray(e)
    end_grad = np.max(np.abs(np.asarray(g)[[0, -1]]).reshape(2, -1), axis=1)
    if check_ends is not None:
        check_ends(end_grad)
    if not bool(ok):
        bad = [i for i in range(len(e_np)) if not np.isfinite(e_np[i])]
        raise ValueError(f"the initial band is not finite or not feasible (images {bad or '?'}"
                         "): energy or gradient non-finite, or a constraint violated")
    if dt_max is None:
        lam = max(float(lam), 4.0 * spring[1] * precondition_scale, 1e-300)
        dt_max = 1.0 / np.sqrt(lam)
    f64 = x.dtype
    state = (x, jnp.zeros_like(x), e, g, jnp.asarray(0.1 * dt_max, f64),
             jnp.asarray(FIRE_ALPHA0, f64), jnp.asarray(0, jnp.int32), jnp.asarray(False),
             jnp.asarray(0, jnp.int32), jnp.asarray(0, jnp.int32), jnp.asarray(0, jnp.int32))
    settings = {"dt_max": jnp.asarray(dt_max, f64), "limit": jnp.asarray(max_iterations, jnp.int32),
                "spring": jnp.asarray(spring, f64), "tol": jnp.asarray(tol, f64),
                "climb_tol": jnp.asarray(climb_tol, f64), "max_move": jnp.asarray(max_move, f64)}
    while True:
        state, per, worst = run(state, args, settings)
        it, climbing, dt = int(state[9]), bool(state[7]), float(state[4])
        worst = float(worst)
        if progress is not None:
            progress(it, worst, climbing)
        done = worst <= tol and (climbing or not climb)
        if done or it >= max_iterations or dt <= 1e-12 * dt_max or not np.isfinite(worst):
            break
    x, e = np.asarray(state[0]), np.asarray(state[2])
    per = np.asarray(per)
    ci = int(state[8]) if climbing else -1
    top = ci if ci >= 0 else int(np.argmax(e[1:-1]) + 1)
    flat = x.reshape(len(x), -1)
    length = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(flat, axis=0), axis=1))])
    minima = tuple(int(i) for i in range(1, len(e) - 1) if e[i] < e[i - 1] and e[i] < e[i + 1])
    finite = bool(np.all(np.isfinite(e)) and np.isfinite(worst))
    highest = int(np.argmax(e[1:-1]) + 1)
    # The climbing force vanishes at any stationary point, a minimum too: a
    # climbing image that is not the band's highest image found no barrier top.
    misplaced = finite and ci >= 0 and e[ci] < e[highest]
    if misplaced:
        top = highest
    converged = finite and done and not misplaced
    if not finite:
        message = "not converged: the band's energies or forces are not finite"
    elif converged:
        message = (f"converged: max perpendicular/climbing force {worst:.3g} <= tol={tol:g} "
                   f"after {it} FIRE steps")
    elif dt <= 1e-12 * dt_max:
        message = (f"not converged: FIRE's step collapsed (every step refused) at max force "
                   f"{worst:.3g} after {it} steps")
    else:
        message = (f"not converged: max_iterations={max_iterations} reached at max force "
                   f"{worst:.3g} > tol={tol:g}" + ("" if climbing or not climb else
                                                   f" (climbing not yet on: climb_tol="
                                                   f"{climb_tol:g})"))
    status = (Status.NONFINITE if not finite else Status.CONVERGED if converged else
              Status.INFEASIBLE_STEPS if dt <= 1e-12 * dt_max else Status.MAX_ITERATIONS)
    if misplaced:
        status = Status.WRONG_STATIONARY_POINT
        message = (f"not converged: the climbing image {ci} came to rest at a stationary point "
                   f"below the band's highest image {highest} (not a barrier top; barriers "
                   f"taken from image {highest}); " + message)
    if minima:
        message += (f"; intermediate minimum at image(s) {list(minima)}: the path has more "
                    "than one barrier, the climbing image finds the highest")
    bf = float(e[top] - e[0]) if finite else float("nan")
    bb = float(e[top] - e[-1]) if finite else float("nan")
    return Band(images=x, energies=e, climbing=ci, barrier_forward=bf, barrier_backward=bb,
                converged=converged, iterations=it, rejected=int(state[10]),
                max_force=worst if finite else float("inf"), perpendicular=per,
                path_length=length, local_minima=minima, end_max_grad=end_grad,
                message=message, status=int(status))


def nudged_elastic_band(value_and_grad, images, args=None, *, spring: float = 1.0,
                        tol: float = 1e-3, max_iterations: int = 100000, climb: bool = True,
                        climb_tol: float | None = None, max_move: float = 0.05,
                        dt_max: float | None = None, feasible=None, project=None,
                        chunk: int = 2000, progress=None) -> Band:
    """Climbing-image NEB for a generic energy (module docstring).

    Args:
      value_and_grad: ``(x, args) -> (E (), dE/dx, shape of x)``, pure JAX,
        hashable (a module-level function: it keys the compilation cache).
      images: (M, ...) float array, M >= 3: the initial band; images[0] and
        images[-1] stay fixed (they should be minima). Any trailing shape.
      args: a pytree passed to ``value_and_grad`` (e.g. constants), traced.
      spring: k of the springs along the band (energy / length^2 units of E),
        or (k_min, k_max): energy-weighted springs, k_max at the highest image
        and k_min at and below the higher end, so that images gather near the
        barrier (spacing ~ 1/k).
      tol: convergence on max |component| of the perpendicular and climbing
        forces (energy / length).
      max_iterations: FIRE steps at most; chunk: steps per jitted call (progress
        is reported between calls).
      climb: use a climbing image; climb_tol: switch it on when the largest
        perpendicular force component is below this (default 10 tol).
      max_move: largest change of any coordinate in one step (length units).
      dt_max: FIRE's largest time step (default: 1/sqrt of the stiffest curvature
        or 4 k_max, measured at the initial band).
      feasible: optional ``(x, args) -> bool`` hard constraint: steps that
        violate it are refused (as are non-finite energies).
      project: optional ``project(f, x) -> f``, a linear projector applied to
        each image's tangent and force f at the image x (the callback form of
        :mod:`~adhesive_shell.optim`, the image as ``args``), e.g. removing
        zero modes: the shell's.
      progress: optional callable(iterations, max_force, climbing) after each chunk.

    Returns:
      :class:`Band` (``end_max_grad`` is NaN here: the shell wrapper fills it).

    Raises ValueError (before any tracing) for a band of fewer than 3 images,
    non-finite or non-float images, or a non-positive tol, spring, max_move.
    """
    if not callable(value_and_grad):
        raise ValueError(f"value_and_grad must be callable, got {value_and_grad!r}")
    for name, f in (("feasible", feasible), ("project", project), ("progress", progress)):
        if f is not None and not callable(f):
            raise ValueError(f"{name} must be callable or None, got {name}={f!r}")
    arr, spring, tol, max_iterations, climb_tol, max_move, dt_max, chunk = _check_band(
        images, spring, tol, max_iterations, climb_tol, max_move, dt_max, chunk)
    return _band(value_and_grad, arr, args, spring=spring, tol=tol,
                 max_iterations=max_iterations, climb=bool(climb), climb_tol=climb_tol,
                 max_move=max_move, dt_max=dt_max, chunk=chunk, project=project,
                 feasible=feasible, progress=progress)


def _resample(points, n):
    """n images at equal arclength along the polyline through ``points`` (P, ...)."""
    flat = points.reshape(len(points), -1)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(flat, axis=0), axis=1))])
    if s[-1] == 0:
        raise ValueError("the two ends of the band are the same shape: no path to find")
    s /= s[-1]
    target = np.linspace(0.0, 1.0, n)
    j = np.clip(np.searchsorted(s, target, side="right") - 1, 0, len(s) - 2)
    w = ((target - s[j]) / np.maximum(s[j + 1] - s[j], 1e-300))[:, None]
    out = (1 - w) * flat[j] + w * flat[j + 1]
    out[0], out[-1] = flat[0], flat[-1]
    return out.reshape((n,) + points.shape[1:])


def align_about_z(x, reference):
    """``x`` (N, 3) moved rigidly (rotation about z, shift in x and y) to the
    least-squares best match of ``reference`` (N, 3): the motions E_tot is
    invariant under. NumPy; lengths in sigma."""
    cx, cr = x[:, :2].mean(axis=0), reference[:, :2].mean(axis=0)
    p, q = x[:, :2] - cx, reference[:, :2] - cr
    angle = np.arctan2(np.sum(p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]), np.sum(p * q))
    c, s = np.cos(angle), np.sin(angle)
    out = np.array(x, dtype=np.float64, copy=True)
    out[:, :2] = p @ np.array([[c, s], [-s, c]]) + cr
    return out


def match_labels(x, reference, mesh: Mesh, mirror: bool = True):
    """``x`` (N, 3) relabelled, mirrored and moved to the best match of
    ``reference``: the same physical shape with the least bead-by-bead RMS
    distance to it.

    E_tot is unchanged by a relabelling of the beads by a rotation of the
    icosahedral mesh (:func:`~adhesive_shell.mesh.symmetries`, 60), by the
    mirror x -> -x (lengths, heights and every n_i . n_j are kept), and by
    the rigid motions of :func:`align_about_z` (the mirror only for scenes
    without a signed volume: ``mirror=False`` leaves it out). Two states found by different
    runs (say a disc continued from one start and a buckled shape from
    another) can be the same shape up to these with different beads at the
    bottom; a band between them bead by bead would roll the shell over.
    This tries the 120 combinations, aligns each about z and keeps the
    closest. NumPy; sigma.
    """
    x, reference = np.asarray(x, dtype=np.float64), np.asarray(reference, dtype=np.float64)
    best, best_d = None, np.inf
    for perm in symmetries(mesh):
        for sign in ((1.0, -1.0) if mirror else (1.0,)):
            y = x[perm] * np.array([sign, 1.0, 1.0])
            y = align_about_z(y, reference)
            d = float(np.sum((y - reference) ** 2))
            if d < best_d:
                best, best_d = y, d
    return best


#: Relative shift of the NEB's preconditioner (degree 6): the setting measured
#: in studies/mep_continuation/report.md. A smaller shift amplifies the smoothest
#: modes more, which shortens FIRE's step through the springs' dt bound.
_NEB_SHIFT = 0.1


@functools.lru_cache(maxsize=16)
def _shell_preconditioner(mesh: Mesh):
    """(P normalised, its largest eigenvalue) for the shell's NEB; cached per
    mesh, so the FIRE kernels compile once."""
    from .precondition import laplacian_preconditioner
    pre = laplacian_preconditioner(mesh, shift=_NEB_SHIFT, normalise=True)
    return pre, pre.largest_eigenvalue


@functools.lru_cache(maxsize=16)
def _shell_functions(mesh: Mesh, scene: Scene):
    """Hashable (value_and_grad, feasible, project) for one mesh and scene."""

    def value_and_grad(x, p):
        return scene.value_and_grad(x, p, mesh)

    def feasible(x, p):
        return scene.feasible(x, p, mesh)

    def project(f, x):
        m = zero_modes(x)
        return f - jnp.einsum("k,kij->ij", jnp.einsum("kij,ij->k", m, f), m)

    return value_and_grad, feasible, project


def minimum_energy_path(params: Params, mesh: Mesh, x_a, x_b, *, via=None, n_images: int = 12,
                        scene: Scene = PAPER_SCENE, spring: float = 1.0, tol: float = 1e-3,
                        climb: bool = True, climb_tol: float | None = None,
                        max_iterations: int = 100000, max_move: float = 0.05,
                        align: bool = True, relabel: bool = True,
                        end_tol: float | None = None,
                        check_saddle: bool = False, chunk: int = 2000,
                        progress=None, precondition: str = "none") -> Band:
    """The MEP of the shell from ``x_a`` to ``x_b`` and its barrier (module docstring).

    Args:
      params: scalar :class:`Params` (eps units; sigma).
      mesh: the shell; x_a, x_b: (N, 3) equilibria of E_tot at ``params`` (sigma),
        e.g. a disc and a ring relaxed at the same constants.
      via: optional (N, 3) shape the initial band passes through (e.g. the
        saddle of :func:`~adhesive_shell.arclength.follow`), or (K, N, 3)
        shapes it passes through in order (e.g. the interior images of a
        band converged at nearby constants: continuing a path in C_b starts
        each band next to its MEP); default: the straight line from x_a to
        x_b. Images at equal spacing along the polyline x_a, via..., x_b.
      n_images: images including the two ends (>= 3).
      scene: the energy terms (default the paper's).
      spring: spring constant along the band (eps/sigma^2), or (k_min, k_max)
        for energy-weighted springs (as :func:`nudged_elastic_band`).
      tol: convergence on the perpendicular/climbing force (eps/sigma).
      climb, climb_tol, max_iterations, max_move (sigma), chunk, progress: as
        :func:`nudged_elastic_band`.
      align: first move x_b rigidly (rotation about z, x/y shift) onto x_a.
      relabel: with ``align``, also relabel and mirror x_b (and each ``via``
        shape) to its copy closest to x_a (:func:`match_labels`): the same
        shape, the same energy, and no band that rolls the shell over.
      end_tol: the ends must be equilibria, max |grad E| <= end_tol (eps/sigma;
        default ``tol``), else ValueError (after one compiled gradient).
      precondition: "none" or "laplacian": FIRE moves each image along P F,
        P the spring-network preconditioner normalised to leave the fine
        modes alone (:func:`~adhesive_shell.precondition.laplacian_preconditioner`,
        ``normalise=True``): the smooth modes along which the band creeps get
        larger steps. Same converged band (P F = 0 iff F = 0); measured in
        studies/mep_continuation/report.md.
      check_saddle: also compute the two lowest Hessian eigenvalues at the
        climbing image (:func:`~adhesive_shell.stability.lowest_modes`; a
        first-order saddle has exactly one negative) into ``saddle_eigenvalues``.

    Returns:
      :class:`Band` with images (n_images, N, 3), energies E_tot (n_images,),
      barriers in eps and ``end_max_grad`` (2,).

    Example:
      >>> disc = relax(Params.create(300., 4.5), mesh, x0=...).positions    # doctest: +SKIP
      >>> band = minimum_energy_path(Params.create(300., 4.5), mesh, disc, ring)  # doctest: +SKIP
      >>> band.barrier_forward, band.converged                         # doctest: +SKIP
    """
    checks.single_params(params, "minimum_energy_path")
    checks.instance(mesh, Mesh, "mesh")
    checks.instance(scene, Scene, "scene")
    n_images = checks.integer(n_images, "n_images", minimum=3)
    checks.choice(precondition, ("none", "laplacian"), "precondition")
    ends = []
    for name, value in (("x_a", x_a), ("x_b", x_b)) + ((("via", via),) if via is not None else ()):
        arr = checks.positions(value, mesh, scene, name)
        if arr.shape != (mesh.n_beads, 3) and not (name == "via" and arr.ndim == 3
                                                   and len(arr) >= 1):
            raise ValueError(f"{name} must have shape ({mesh.n_beads}, 3)"
                             + (f" or (K, {mesh.n_beads}, 3)" if name == "via" else "")
                             + f", got {arr.shape}")
        ends.append(arr)
    end_tol = None if end_tol is None else checks.real(end_tol, "end_tol", minimum=0)
    for name, f in (("progress", progress),):
        if f is not None and not callable(f):
            raise ValueError(f"{name} must be callable or None, got {name}={f!r}")
    x_a = ends[0]
    via_shapes = [] if via is None else list(ends[2].reshape(-1, mesh.n_beads, 3))

    def band_start(aligned):
        knots = [x_a] + [aligned(k) for k in via_shapes] + [aligned(ends[1])]
        return knots[-1], _resample(np.stack(knots), n_images)

    # Every value is checked on the rigidly aligned band before anything is
    # evaluated or compiled; the relabelled band replaces it after.
    x_b, images = band_start(lambda y: align_about_z(y, x_a) if align else y)
    _, spring, tol, max_iterations, climb_tol, max_move, _, chunk = _check_band(
        images, spring, tol, max_iterations, climb_tol, max_move, None, chunk)
    if align and relabel:
        # The mirror keeps E_tot only in scenes without a signed volume: used
        # where one energy evaluation says so.
        def energy(y):
            return float(scene.value_and_grad(jnp.asarray(y), params, mesh)[0])
        e_b = energy(x_b)
        mirror = abs(energy(x_b * np.array([-1.0, 1.0, 1.0])) - e_b) <= 1e-9 * max(1.0, abs(e_b))
        x_b, images = band_start(lambda y: match_labels(y, x_a, mesh, mirror))
    end_tol = tol if end_tol is None else end_tol
    p64 = jax.tree_util.tree_map(lambda v: jnp.asarray(v, jnp.float64), params)
    m64 = mesh.astype(jnp.float64)
    vg, feasible, project = _shell_functions(m64, scene)

    def check_ends(end_grad):
        for name, v in zip(("x_a", "x_b"), end_grad):
            if not v <= end_tol:
                raise ValueError(f"{name} is not an equilibrium at these constants: max|grad E|"
                                 f"={v:.3g} > end_tol={end_tol:g} eps/sigma; relax it first")

    pre, pre_scale = _shell_preconditioner(m64) if precondition == "laplacian" else (None, 1.0)
    band = _band(vg, images, p64, spring=spring, tol=tol, max_iterations=max_iterations,
                 climb=bool(climb), climb_tol=climb_tol, max_move=max_move, dt_max=None,
                 chunk=chunk, project=project, feasible=feasible, progress=progress,
                 check_ends=check_ends, precondition=pre, precondition_scale=pre_scale)
    end_grad = band.end_max_grad
    message = band.message + (f"; ends are equilibria (max|grad E| {end_grad[0]:.2g}, "
                              f"{end_grad[1]:.2g} eps/sigma)")
    eig = None
    if check_saddle and band.climbing >= 0:
        from .stability import lowest_modes
        modes = lowest_modes(params, mesh, band.images[band.climbing], k=2, scene=scene)
        eig = np.asarray(modes.eigenvalues)
        index = int(np.sum(eig < 0))
        message += (f"; climbing image: {index} negative Hessian eigenvalue(s) of the lowest "
                    f"two ({eig[0]:.3g}, {eig[1]:.3g} eps/sigma^2)"
                    + (": a first-order saddle" if index == 1 else ": NOT a first-order saddle"))
    return dataclasses.replace(band, end_max_grad=end_grad, message=message,
                               saddle_eigenvalues=eig)
