"""adhesive_shell: thin elastic spherical shells adhering to a substrate, in JAX.

The model of Tamura, Komura and Kato, "Adhesion induced buckling of spherical
shells": a triangulated sphere with spring stretching (eq. 1), normal-normal
bending (eq. 2) and a 12-3 van der Waals attraction to the plane z = 0 (eq. 3).
Lengths are in units of sigma, energies in units of eps.

What a user needs:

* ``icosphere(nu, radius)``: the shell (``Mesh``); the paper's is ``icosphere(9, 0.75)``.
* ``Params.create(C_s, C_b, eps=1, sigma=1)``: constants, scalars or arrays (a batch).
* ``relax(params, mesh)``: minimize E_tot; a batch of params relaxes in one vmapped
  call. Returns a ``Relaxation`` (positions, energies, converged, iterations, ...).
* ``observe(relaxation, mesh)``: Delta, H/R, contact, shape class, ridges, ...
* ``Scene`` and the terms ``Stretching``, ``Bending``, ``Adhesion``: what acts on
  the shell; ``PAPER_SCENE`` is the paper's. Beyond the paper: ``Floor``,
  ``Plate``, ``PointForce``, ``Pressure``, ``SelfAvoidance`` (their array
  parameters go in ``Params.create(..., plate_height=...)``);
  ``adhesive_shell.compress`` presses the shell between floor and plate.
* ``initial_positions(mesh, seed)``: the documented perturbed-sphere start.
* ``phase_diagram(cs_values, cb_values, protocol)``: a (C_s, C_b) grid in one jitted
  call per chunk ("fresh", "down", "up"); ``phase_diagrams`` for several
  protocols at once; ``adhesive_shell.transition`` analyses the two branches
  (coexistence, C_b*, jumps, critical point).
* ``adhesive_shell.figures.branch_study`` and ``adhesive_shell.reproduce.reproduce``:
  the paper's Figures 2-5 and the paper-vs-ours table.

Float64 needs ``jax.config.update("jax_enable_x64", True)`` before use; without
it everything runs in float32 (with a looser default tolerance).
"""

from .energy import (ADHESION_PREFACTOR, PAPER_SCENE, WELL_HEIGHT, Adhesion, Bending, Floor,
                     Params, Plate, PointForce, Pressure, Scene, SelfAvoidance, Stretching,
                     adhesion_potential)
from .mesh import Mesh, icosphere
from .observables import (asphericity, classify, contact, effective_thickness,
                          indentation, inertia_tensor, observe)
from .optim import STATUS_MESSAGES, SolverConfig, Status, minimise
from .solve import Relaxation, default_tol, initial_positions, relax
from .sweep import PhaseDiagram, phase_diagram, phase_diagrams

__version__ = "0.1.0"

__all__ = [
    "ADHESION_PREFACTOR", "PAPER_SCENE", "WELL_HEIGHT", "Adhesion", "Bending", "Params",
    "Scene", "Stretching", "adhesion_potential", "Mesh", "icosphere", "asphericity",
    "classify", "contact", "effective_thickness", "indentation", "inertia_tensor",
    "observe", "STATUS_MESSAGES", "SolverConfig", "Status", "minimise", "Relaxation",
    "default_tol", "initial_positions", "relax", "PhaseDiagram", "phase_diagram",
    "phase_diagrams", "Floor", "Plate", "PointForce", "Pressure", "SelfAvoidance",
]
