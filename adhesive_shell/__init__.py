"""adhesive_shell: thin elastic spherical shells adhering to a substrate, in JAX.

The model of Tamura, Komura and Kato, "Adhesion induced buckling of spherical
shells": a triangulated sphere with spring stretching (eq. 1), normal-normal
bending (eq. 2) and a 12-3 van der Waals attraction to the plane z = 0 (eq. 3);
docs/model.md states it in full. Lengths are in units of sigma, energies in
units of eps; N is the number of beads, (S, B) a grid of S values of C_s by B
values of C_b.

Float64 needs ``jax.config.update("jax_enable_x64", True)`` before use; without
it everything runs in float32 (with a looser default tolerance).

The namespace comes in two tiers.

The physics, here at the top level
  * set up: ``icosphere`` (a ``Mesh``), ``Params``, ``Scene`` and its terms
    (``Stretching``, ``Bending``, ``Adhesion``, ``Floor``, ``Plate``,
    ``PointForce``, ``Pressure``, ``SelfAvoidance``; ``PAPER_SCENE``),
    ``initial_positions``;
  * relax and observe: ``relax`` (a ``Relaxation``), ``default_tol``,
    ``observe``, ``bead_energies``;
  * phase diagrams: ``phase_diagram``, ``phase_diagrams`` (a ``PhaseDiagram``),
    ``branch_study``;
  * derivatives and fits: ``equilibrium``, ``sensitivity``, ``fit`` (a
    ``FitResult``) and its partial targets ``HeightMap`` (AFM) and
    ``Silhouette`` (a side view), ``fit_many`` (a population of shapes, a
    ``PopulationFit``);
  * stability and barriers: ``lowest_modes``, ``relax_to_minimum``, ``follow``
    (a branch of equilibria through its folds), ``minimum_energy_path`` (a
    ``Band``);
  * files: ``export`` (shapes to VTU, PLY or OBJ through meshio, the
    ``export`` extra; the module's other names via
    ``from adhesive_shell.exporting import ...``).

Everything else, from its submodule
  * ``adhesive_shell.optim``: the hand-written iterative methods
    (``minimise``, ``SolverConfig``, ``Status``, ``STATUS_MESSAGES``, FIRE,
    Lanczos, linear CG, Levenberg-Marquardt, chord Newton), every callback
    ``fn(x, args)``;
  * ``.energy`` (``adhesion_potential``, ``ADHESION_PREFACTOR``,
    ``WELL_HEIGHT``), ``.mesh``, ``.solve``, ``.observables`` (``asphericity``,
    ``indentation``, ``contact``, ``classify`` ...);
  * ``.sweep`` (phase diagrams, branches, ``save_phase``), ``.transition``
    (C_b*, coexistence, the critical point), ``.paper`` (Figures 2-5 and
    ``reproduce``: everything the paper reports, with a paper-vs-ours table);
  * ``.fitting`` (``loss_landscape``, ``sample_cloud``), ``.measurement``
    (``height_map``, ``silhouette``: synthetic measurements), ``.implicit``,
    ``.stability`` (``screen``), ``.arclength`` (``Branch``,
    ``stability_changes``, ``barriers``), ``.neb`` (``nudged_elastic_band``,
    ``match_labels``), ``.compress``;
  * ``.plot`` (``shell_views``, ``view3d``, ``gallery``, ``phase_map``),
    ``.archive`` (the ``shell.npz`` format), ``.progress``, ``.checks``;
  * ``.parallel`` (worker processes, jobs of several processes), ``.cache``
    (``enable_compilation_cache``: compiled programs kept on disk, as the
    command line does).

Results are dataclasses; those of a solve carry ``converged``, ``status`` and
``message``. Long computations (phase diagrams, branch studies, reproduce, fit)
draw a progress bar on stderr; ``progress=False`` silences it. ``__version__``
is the installed version (from the package metadata, set in pyproject.toml).
"""

from importlib.metadata import PackageNotFoundError, version as _version

from .energy import (PAPER_SCENE, Adhesion, Bending, Floor, Params, Plate, PointForce, Pressure,
                     Scene, SelfAvoidance, Stretching)
from .mesh import Mesh, icosphere
from .observables import bead_energies, observe
from .solve import Relaxation, default_tol, initial_positions, relax
from .sweep import PhaseDiagram, branch_study, phase_diagram, phase_diagrams
from .implicit import equilibrium, sensitivity
from .fitting import FitResult, PopulationFit, fit, fit_many
from .measurement import HeightMap, Silhouette
from .stability import lowest_modes, relax_to_minimum
from .arclength import follow
from .neb import Band, minimum_energy_path
from .exporting import export

try:
    __version__ = _version("adhesive_shell")
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "unknown"

__all__ = [
    "Mesh", "icosphere", "Params", "Scene", "Stretching", "Bending", "Adhesion", "Floor",
    "Plate", "PointForce", "Pressure", "SelfAvoidance", "PAPER_SCENE", "initial_positions",
    "relax", "Relaxation", "default_tol", "observe", "bead_energies",
    "phase_diagram", "phase_diagrams", "PhaseDiagram", "branch_study",
    "equilibrium", "sensitivity", "fit", "FitResult", "fit_many", "PopulationFit", "HeightMap",
    "Silhouette",
    "lowest_modes", "relax_to_minimum", "follow", "minimum_energy_path", "Band",
    "export", "__version__",
]
