"""Helpers shared by the studies (``studies/<name>/run.py``).

Importing this module turns float64 on and puts the repository root on
``sys.path`` (so a study runs from a checkout without installing the
package). Each ``run.py`` starts with::

    import os, sys
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
    import common

Contents:

* paths: :data:`ROOT`, :data:`STUDIES`, :data:`CACHE_DIR` (``studies/.cache/``,
  git-ignored: every cached relaxation, trace and band), :data:`BRANCHES`
  (the arclength traces and minima continuations), :data:`MEP_CACHE`,
  :data:`DOCS_RESULTS` (the committed outputs of
  ``adhesive-shell reproduce --out docs/results``); :func:`write_markdown`.
* the paper's mesh :data:`PAPER_MESH` and :func:`hr` (H/R of a shape on a mesh).
* arclength branches (studies s_curve, spinodal_lines, stable_states,
  mep_critical): :func:`as_branch`, :func:`limit`, :func:`junction`,
  :func:`load_study`, :func:`distance`, :func:`newest`, :func:`cb_grid`,
  :data:`MINIMA_SOLVE`.
* minimum energy paths at C_s = 300 (mep, mep_break, mep_cbstar,
  mep_continuation, mep_critical): :data:`MEP_CS`, :data:`MEP_DEEP`,
  :data:`MEP_SWEEP_CB`, :func:`relaxed`, :func:`run_band`, :func:`fmt_band`,
  :func:`draw_transition_states`, :func:`continuation_path`,
  :func:`run_continued`.
* shapes seen in part (partial_views, fit_recovery): :func:`measure_partial`.
* meshes at the paper's spring length (size_effect, size_large):
  :func:`paper_spacing_mesh`, :func:`relax_cached`, :func:`far_share`.
* the scaling grid (scaling, self_intersection): :data:`SCALING_CS`,
  :data:`SCALING_CB`, :data:`SCALING_CACHE`.
"""

import glob
import hashlib
import json
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

STUDIES = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(STUDIES)
sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

import adhesive_shell as a  # noqa: E402

#: Every study's cache (git-ignored).
CACHE_DIR = os.path.join(STUDIES, ".cache")
#: Arclength traces (s_curve, spinodal_lines) and minima continuations
#: (stable_states, mep_critical).
BRANCHES = os.path.join(CACHE_DIR, "branches")
#: The committed outputs of ``adhesive-shell reproduce --out docs/results``.
DOCS_RESULTS = os.path.join(ROOT, "docs", "results")


def write_markdown(path, lines):
    """Write ``lines`` to the file ``path`` and say so."""
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    print("wrote", path)


def rel(path):
    """``path`` relative to the repository root (for reports)."""
    return os.path.relpath(path, ROOT)


# ---------------------------------------------------------------- the paper's mesh

#: The paper's shell: nu = 9, R = 0.75 sigma (N = 812).
PAPER_MESH = a.icosphere(9, 0.75)


def hr(x, mesh):
    """H/R of the shape ``x`` on ``mesh``."""
    from adhesive_shell.observables import indentation
    return float(indentation(x, mesh.radius, mesh.rest_height))


# ---------------------------------------------------------------- arclength branches

def as_branch(d):
    """A Branch from the cached arrays of a trace (folds found as follow finds them)."""
    from adhesive_shell.arclength import Branch, find_folds
    v, dl, E, hr_ = d["values"], d["dlam_ds"], d["E_tot"], d["H_over_R"]
    folds = find_folds(v, dl, E, hr_)
    return Branch(parameter="C_b", values=v, positions=d["positions"], E_tot=E, energies={},
                  H_over_R=hr_, Delta=d["Delta"], max_grad=d["max_grad"], dlam_ds=dl,
                  eigenvalues=d["eigenvalues"], index=d["index"], folds=folds, converged=True,
                  message=str(d["message"]))


def limit(d):
    """(first stability change or None, start index, the branch) of a cached trace."""
    from adhesive_shell.arclength import stability_changes
    b = as_branch(d)
    ch = stability_changes(b)
    return (ch[0] if ch else None), int(b.index[0]), b


def junction(ring, disc, dcb=0.02, dhr=0.002, zero=1e-3):
    """C_b where the ring trace meets the disc at the disc's limit (a point of
    the ring trace within ``dcb`` of it in C_b and ``dhr`` of the disc's H/R
    there, with an eigenvalue within ``zero`` of 0: both branches at one
    bifurcation point), else None."""
    if ring is None or disc is None:
        return None
    dl = limit(disc)[0]
    if dl is None:
        return None
    v, h = np.asarray(ring["values"]), np.asarray(ring["H_over_R"])
    eig = np.min(np.abs(np.asarray(ring["eigenvalues"])), axis=1)
    near = (np.abs(v - dl["value"]) < dcb) & (np.abs(h - dl["H_over_R"]) < dhr) & (eig < zero)
    return float(v[np.argmax(near)]) if near.any() else None


def load_study(directory=DOCS_RESULTS):
    """The committed branch study (``adhesive-shell reproduce --out docs/results``:
    its down.npz and up.npz) as :func:`adhesive_shell.sweep.branch_study`
    returns it, or None."""
    from adhesive_shell.sweep import PhaseDiagram, study_from_branches

    paths = [os.path.join(directory, f"{p}.npz") for p in ("down", "up")]
    if not all(os.path.exists(p) for p in paths):
        return None
    names = ("E_s", "E_b", "W", "E_tot", "Delta", "H_over_R", "converged", "status",
             "iterations", "n_evals", "max_grad", "shape_class", "ridges")
    diagrams = []
    for path in paths:
        d = np.load(path)
        diagrams.append(PhaseDiagram(C_s=d["C_s"], C_b=d["C_b"], protocol=str(d["protocol"]),
                                     data={k: d[k] for k in names}))
    return study_from_branches(*diagrams)


#: ``relax_to_minimum`` settings of the minima continuations (stable_states, mep_critical).
MINIMA_SOLVE = dict(tol=1e-8, max_iterations=50000, precondition="laplacian")


def distance(x, y):
    """``observables.shape_distance`` (sigma) as a float: the RMS difference
    of two shapes' sorted bead heights and sorted distances from the
    vertical axis through the centroid, blind to bead labels."""
    return float(a.observables.shape_distance(np.asarray(x), np.asarray(y)))


def cb_grid(a0, a1, step):
    """C_b from ``a0`` to ``a1`` (either way) in steps of ``step``, rounded to 6 digits."""
    n = int(round(abs(a1 - a0) / step))
    return np.round(a0 + np.sign(a1 - a0) * step * np.arange(n + 1), 6)


def newest(kind, cs, step=None):
    """The most recently written cached minima continuation ``kind`` ('down'
    or 'up', stable_states) at ``cs`` (any start; any step unless ``step``),
    or None."""
    pattern = f"stable_{kind}_cs{cs:g}_step{'*' if step is None else f'{step:g}'}_from*.npz"
    paths = [p for p in glob.glob(os.path.join(BRANCHES, pattern)) if not p.endswith(".tmp.npz")]
    return dict(np.load(max(paths, key=os.path.getmtime))) if paths else None


# ---------------------------------------------------------------- minimum energy paths

#: Every finished band (and the sweeps its ends come from).
MEP_CACHE = os.path.join(CACHE_DIR, "mep")
MEP_CS = 300.0
#: Disc <-> deep ring bands of the mep study, each written as it finishes.
MEP_DEEP_CB = (4.7, 5.1, 4.5, 4.3, 4.97, 4.9)
#: The sweeps whose disc (down) and deep ring (up) are the bands' ends.
MEP_SWEEP_CB = np.unique(np.round(np.concatenate([np.arange(3.0, 5.201, 0.1), MEP_DEEP_CB]), 6))
#: Disc <-> deep ring bands: energy-weighted springs (images gather at the
#: barrier, which is narrow next to the long descent into the deep ring),
#: a looser tol and an iteration cap to fit the time budget.
MEP_DEEP = dict(spring=(1.0, 10.0), tol=3e-3, climb_tol=1e-2, max_iterations=15000)
#: Relaxation of a band's ends.
MEP_RELAX = dict(tol=1e-9, max_iterations=50000)


def relaxed(cb, mesh, x0, cs=MEP_CS):
    """The state relaxed from ``x0`` at (cs, cb) to ``MEP_RELAX``: (positions, E_tot)."""
    r = a.relax(a.Params.create(cs, cb), mesh, x0=x0, **MEP_RELAX)
    if not bool(r.converged):
        raise SystemExit(f"relaxation at C_b={cb} did not converge: {r.message}")
    return np.asarray(r.positions), float(r.E_tot)


def run_band(name, cb, mesh, x_a, x_b, settings, log, via=None, source=None, cs=MEP_CS):
    """One NEB (started through ``via``, if given, described by ``source``),
    from the cache ``MEP_CACHE/<name>.npz`` when done before with the same
    settings and source. A cached file without a key (mep_continuation's
    first ones, whose name holds a digest of settings and source) is taken as
    it is. Returns (band dict, cached)."""
    from adhesive_shell.neb import minimum_energy_path
    path = os.path.join(MEP_CACHE, f"{name}.npz")
    key = repr(sorted(settings.items())) + ("" if source is None else f"; from {source}")
    if os.path.exists(path):
        d = dict(np.load(path, allow_pickle=False))
        if str(d.get("key", key)) == key:
            return {k: (v.item() if v.ndim == 0 else v) for k, v in d.items()}, True
    t0 = time.perf_counter()
    band = minimum_energy_path(a.Params.create(cs, cb), mesh, x_a, x_b, via=via,
                               check_saddle=True,
                               progress=lambda it, f, c: log(
                                   f"  {name}: {it} steps, max force {f:.2e}, climbing {c}, "
                                   f"{time.perf_counter() - t0:.0f} s"), **settings)
    wall = time.perf_counter() - t0
    # Without a climbing image: the highest interior image, as Band's barriers.
    ci = band.climbing if band.climbing >= 0 else int(np.argmax(band.energies[1:-1]) + 1)
    out = dict(key=key, cb=cb, images=band.images, energies=band.energies, climbing=ci,
               barrier_forward=band.barrier_forward, barrier_backward=band.barrier_backward,
               converged=band.converged, iterations=band.iterations, rejected=band.rejected,
               max_force=band.max_force, path_length=band.path_length,
               local_minima=np.array(band.local_minima, dtype=int),
               saddle_eigenvalues=(band.saddle_eigenvalues if band.saddle_eigenvalues
                                   is not None else np.full(2, np.nan)),
               end_max_grad=band.end_max_grad, message=band.message, wall=wall,
               hr_ts=hr(band.images[ci], mesh), source=source or "straight line")
    os.makedirs(MEP_CACHE, exist_ok=True)
    np.savez(path + ".tmp.npz", **out)
    os.replace(path + ".tmp.npz", path)
    return out, False


def fmt_band(b):
    """Table cells; barriers from the highest interior image, flagged when the
    climbing image is not it (bands cached before neb.py checked this)."""
    e = b["energies"]
    top = int(np.argmax(e[1:-1]) + 1)
    w = b["saddle_eigenvalues"]
    ok = b["converged"] and top == b["climbing"]
    note = "" if top == b["climbing"] else (f"; climbing image {b['climbing']} is not the top "
                                            f"(image {top}): it sits at E - E_disc = "
                                            f"{e[b['climbing']] - e[0]:.4f}")
    return (f"{e[top] - e[0]:.4f} | {e[top] - e[-1]:.4f} | {b['hr_ts']:.4f} | "
            f"{w[0]:.3g}, {w[1]:.3g} | {'yes' if ok else 'NO'} "
            f"({b['iterations']} steps, max force {b['max_force']:.1e}{note}) | {b['wall']:.0f} s")


def draw_transition_states(fig, mesh, shown, cs=MEP_CS):
    """The climbing images of ``shown`` [(title, band dict)] as side/bottom
    views coloured by bending energy, along the lower row of ``fig``."""
    import matplotlib.pyplot as plt
    from adhesive_shell.plot import shell_views
    for n, (title, b) in enumerate(shown):
        f = shell_views(b["images"][b["climbing"]], mesh, color="E_b",
                        params=a.Params.create(cs, float(b["cb"])), title=title)
        f.canvas.draw()
        img = np.asarray(f.canvas.buffer_rgba())
        plt.close(f)
        ax = fig.add_subplot(2, len(shown), len(shown) + n + 1)
        ax.imshow(img)
        ax.axis("off")


def continuation_path(cb, settings, source):
    """Where mep_continuation's band at ``cb`` with these settings, started
    from ``source``, is cached."""
    key = repr((sorted(settings.items()), source))
    return os.path.join(MEP_CACHE,
                        f"cont_{cb:g}_{hashlib.sha1(key.encode()).hexdigest()[:10]}.npz")


def run_continued(cb, mesh, xd, xr, via, source, settings, log):
    """One band of mep_continuation (:func:`run_band`), cached under a name
    that holds C_b and a digest of the settings and the source band."""
    name = os.path.basename(continuation_path(cb, settings, source))[:-len(".npz")]
    return run_band(name, cb, mesh, xd, xr, settings, log, via=via, source=source)


# ---------------------------------------------------------------- the paper's spring length

def paper_spacing_mesh(nu):
    """The frequency-nu icosphere whose mean spring length is the paper's (nu = 9, R = 0.75)."""
    target = a.icosphere(9, 0.75).mean_spring_length
    radius = target / a.icosphere(nu, 1.0).mean_spring_length
    return a.icosphere(nu, radius)


def relax_cached(path, mesh, cs, cb, x0, tol=1e-6, max_iterations=30000):
    """One relaxation at (C_s, C_b) from ``x0`` (None: the perturbed sphere),
    cached in the file ``path``: (positions, record of its observables)."""
    from adhesive_shell.observables import asphericity, classify, indentation
    from adhesive_shell.optim import Status
    if os.path.exists(path):
        with np.load(path) as f:
            return f["positions"], json.loads(str(f["record"]))
    t0 = time.perf_counter()
    r = a.relax(a.Params.create(C_s=cs, C_b=cb), mesh, x0=x0, tol=tol,
                max_iterations=max_iterations)
    x = np.asarray(r.positions, dtype=np.float64)
    letter, ridges, det = classify(x, mesh, 1.0)
    c = det["contact"]
    rec = dict(C_s=cs, C_b=cb, shape_class=letter, ridges=int(ridges),
               H_over_R=float(indentation(x, float(np.asarray(mesh.radius)), mesh.rest_height)),
               Delta=float(asphericity(x)), contact="ring" if c["is_ring"] else "disc",
               n_contact=int(c["n_contact"]), contact_radius=float(c["radius"]),
               **{k: float(v) for k, v in r.energies.items()},
               E_tot=float(r.E_tot), converged=bool(r.converged),
               status=Status(int(r.status)).name, max_grad=float(r.max_grad),
               iterations=int(r.iterations), seconds=time.perf_counter() - t0)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path + ".tmp.npz"
    np.savez(tmp, positions=x, record=json.dumps(rec))
    os.replace(tmp, path)
    return x, rec


def far_share(x):
    """Share of the adhesion energy W carried by beads not in contact (z above
    the well, 2^(2/9) sigma): how far from the wall the attraction acts."""
    from adhesive_shell.energy import WELL_HEIGHT, adhesion_potential
    z = np.asarray(x, dtype=np.float64)[:, 2]
    w = np.asarray(adhesion_potential(z))
    return float(w[z >= WELL_HEIGHT].sum() / w.sum())


# ---------------------------------------------------------------- the scaling grid

SCALING_CS = (100.0, 200.0, 400.0, 800.0, 1600.0)
SCALING_CB = (1.5, 2.2, 3.3, 5.0, 7.5, 11.0, 16.0, 24.0, 35.0, 50.0)
#: The chunk cache of the scaling grid's sweeps (down and fresh), read by self_intersection.
SCALING_CACHE = os.path.join(CACHE_DIR, "scaling")


def measure_partial(kind, x, faces, rng):
    """Shape x (N, 3) measured in part, as studies/partial_views defines each
    kind: "height map" (measurement.height_map, pixels 0.08 sigma, z noise
    2e-3 sigma), "side view" (measurement.silhouette, 60 heights, noise 2e-3
    sigma) or "confocal without contact" (fitting.sample_cloud, 500 points,
    noise 1e-3 sigma, those above z = 1.6 sigma)."""
    from adhesive_shell.fitting import sample_cloud
    from adhesive_shell.measurement import height_map, silhouette

    if kind == "height map":
        return height_map(x, faces, rng, spacing=0.08, noise=2e-3)
    if kind == "side view":
        return silhouette(x, faces, rng, levels=60, noise=2e-3)
    cloud = sample_cloud(x, faces, rng, 500, 1e-3)
    return cloud[cloud[:, 2] > 1.6]
