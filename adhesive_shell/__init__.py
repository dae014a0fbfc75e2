"""adhesive_shell: thin elastic spherical shells adhering to a substrate, in JAX.

The model of Tamura, Komura and Kato, "Adhesion induced buckling of spherical
shells": a triangulated sphere with spring stretching (eq. 1), normal-normal
bending (eq. 2) and a 12-3 van der Waals attraction to the plane z = 0 (eq. 3).
Lengths are in units of sigma, energies in units of eps; N is the number of
beads, (S, B) a grid of S values of C_s by B values of C_b.

Float64 needs ``jax.config.update("jax_enable_x64", True)`` before use; without
it everything runs in float32 (with a looser default tolerance). The notebooks
in ``notebooks/`` show each step; README has a table of question -> function.

Set up a shell
  * ``icosphere(nu, radius, orientation)``: the shell (``Mesh``, N = 10 nu^2 + 2);
    the paper's is ``icosphere(9, 0.75)`` (N = 812).
  * ``Params.create(C_s, C_b, eps=1, sigma=1)``: constants (eps units; sigma),
    scalars or arrays of one batch shape.
  * ``Scene`` and the terms ``Stretching``, ``Bending``, ``Adhesion``: what acts
    on the shell; ``PAPER_SCENE`` is the paper's. ``adhesion_potential(z)``,
    ``ADHESION_PREFACTOR``, ``WELL_HEIGHT``: eq. (3) and its well. Beyond the
    paper: ``Floor``, ``Plate``, ``PointForce``, ``Pressure``, ``SelfAvoidance``
    (their array parameters go in ``Params.create(..., plate_height=...)``);
    ``adhesive_shell.compress`` presses the shell between floor and plate.
  * ``initial_positions(mesh, seed)``: the documented perturbed-sphere start (N, 3).

Relax and observe
  * ``relax(params, mesh)``: minimise E_tot; a batch of params relaxes in one
    vmapped call. Returns a ``Relaxation`` (positions (..., N, 3), energies,
    converged, status, iterations, max_grad ...). ``default_tol(dtype)``: the
    tolerance on max |grad E| (eps/sigma); ``SolverConfig``, ``minimise``,
    ``Status``, ``STATUS_MESSAGES``: the solver underneath.
  * ``observe(relaxation, mesh)``: Delta, H/R, contact, shape class, ridges ...
    as plain numbers; the pieces: ``asphericity``, ``indentation``,
    ``inertia_tensor``, ``contact``, ``classify``, ``effective_thickness``.
  * ``bead_energies(x, params, mesh)``: each bead's share of E_s, E_b, W (N,).

Pictures (``adhesive_shell.plot``)
  * ``shell_views(r, mesh, color="E_b")``: side over bottom view, coloured by a
    per-bead quantity; ``view3d``: a 3D view; ``gallery``: a batch side by
    side; ``phase_map(diagram)``: a phase diagram as a coloured grid.

Phase diagrams and the transition
  * ``phase_diagram(cs_values, cb_values, protocol)``: a (S, B) grid in one
    jitted call per chunk ("fresh", "down", "up"), a ``PhaseDiagram``;
    ``phase_diagrams`` for several protocols at once.
  * ``branch_study(cs_values, cb_values, mesh)``: both branches, every row's
    coexistence range, C_b* and jumps, and the critical point
    (``adhesive_shell.transition``); ``adhesive_shell.figures`` draws Figures 2-5.
  * ``reproduce(out_dir)``: everything the paper reports, with a paper-vs-ours table.

Derivatives, fits and stability
  * ``equilibrium(params, mesh)``: a relaxed shape differentiable in the
    constants (implicit differentiation); ``sensitivity``: dx*/dC by Hessian solves.
  * ``fit(target, mesh)``: C_s and C_b (with standard errors) from a point cloud
    (M, 3) or from observables; a ``FitResult``. ``loss_landscape``: its loss
    on a grid; ``sample_cloud``: a synthetic noisy measurement of a shape.
  * ``lowest_modes(params, mesh, positions)``: the lowest Hessian eigenvalues
    (eps/sigma^2): is a state a minimum or a saddle? ``relax_to_minimum``:
    relax, and push a saddle off along its negative mode until it is a minimum.
  * ``adhesive_shell.arclength.follow(params, mesh, x0)``: the branch of
    equilibria through folds (pseudo-arclength in C_b), its stability index,
    the folds (spinodals) and, with ``arclength.barriers``, the barrier.
  * ``minimum_energy_path(params, mesh, x_a, x_b)``: the climbing-image nudged
    elastic band between two minima (images (M, N, 3), energies, barriers in
    eps, the transition state), a ``Band``; ``nudged_elastic_band`` is the
    same for any energy of an array (``adhesive_shell.neb``).

``fit`` and ``reproduce`` here are the functions; their modules are reached as
``from adhesive_shell.fit import ...`` and ``from adhesive_shell.reproduce import ...``.

Long computations (phase diagrams, branch studies, reproduce, fit) draw a
progress bar on stderr; ``progress=False`` silences it (``adhesive_shell.progress``).
"""

from .energy import (ADHESION_PREFACTOR, PAPER_SCENE, WELL_HEIGHT, Adhesion, Bending, Floor,
                     Params, Plate, PointForce, Pressure, Scene, SelfAvoidance, Stretching,
                     adhesion_potential)
from .mesh import Mesh, icosphere
from .observables import (asphericity, bead_energies, classify, contact, effective_thickness,
                          indentation, inertia_tensor, observe)
from .optim import STATUS_MESSAGES, SolverConfig, Status, minimise
from .solve import Relaxation, default_tol, initial_positions, relax
from .sweep import PhaseDiagram, phase_diagram, phase_diagrams
from .figures import branch_study
from .reproduce import reproduce
from .implicit import equilibrium, sensitivity
from .fit import FitResult, fit, loss_landscape, sample_cloud
from .stability import lowest_modes, relax_to_minimum
from .neb import Band, minimum_energy_path, nudged_elastic_band
from .plot import gallery, phase_map, shell_views, view3d

__version__ = "0.1.0"

__all__ = [
    "ADHESION_PREFACTOR", "PAPER_SCENE", "WELL_HEIGHT", "Adhesion", "Bending", "Params",
    "Scene", "Stretching", "adhesion_potential", "Mesh", "icosphere", "asphericity",
    "bead_energies", "classify", "contact", "effective_thickness", "indentation",
    "inertia_tensor", "observe", "STATUS_MESSAGES", "SolverConfig", "Status", "minimise",
    "Relaxation", "default_tol", "initial_positions", "relax", "PhaseDiagram",
    "phase_diagram", "phase_diagrams", "branch_study", "reproduce", "equilibrium",
    "sensitivity", "fit", "FitResult", "loss_landscape", "sample_cloud", "lowest_modes",
    "relax_to_minimum",
    "Band", "minimum_energy_path", "nudged_elastic_band",
    "shell_views", "view3d", "gallery", "phase_map",
    "Floor", "Plate", "PointForce", "Pressure", "SelfAvoidance",
]
