"""The paper's model in LAMMPS, the engine a physicist would otherwise pick
(the LAMMPS baseline of benchmarks/speed_accuracy.py). Needs the PyPI package
``lammps`` (``pip install "lammps[mpi]"``, or ``make bench-deps``);
:func:`available` says whether it can be loaded and why not.

Mapping (lengths in sigma, energies in eps, ``units lj``, ``atom_style molecular``):

* Stretching, eq. (1): ``bond_style harmonic``, E = K (r - r0)^2, so
  K = C_s / (2 L0^2) and r0 = L0. Springs are grouped into one bond type per
  distinct rest length (rest lengths equal to 1e-12 relative share a type;
  the icosphere at nu = 9 has 24 types).
* Bending, eq. (2): one dihedral i-j-k-l per hinge, j-k the shared edge, i and
  l the beads opposite it in the two triangles, ``dihedral_style harmonic``
  with K = C_b, d = +1, n = 1: E = C_b (1 + cos phi). LAMMPS's phi is 180
  degrees for a flat (trans) hinge, where the two outward normals agree, so
  the angle between the normals is theta = pi - phi and
  (1/2) C_b |n_a - n_b|^2 = C_b (1 - cos theta) = C_b (1 + cos phi), exactly.
* Adhesion, eq. (3): ``fix wall/lepton zlo 0.0 "A*(r^-12 - r^-3)" rc`` with
  A = (2^(8/3)/3) eps (sigma = 1), ``fix_modify energy yes`` so that the
  minimizer sees its energy. LAMMPS shifts a wall potential to zero at the
  cutoff; the shift N V(rc) (rc = 50) is added back in :meth:`LammpsShell.energies`.

Minimization: ``min_style cg`` (Polak-Ribiere), ``min_modify norm inf`` so that
``ftol`` is max_i |F_i component| = max |grad E|, the package's test, and
``etol = 0``. ``line forcezero`` (a line search on the directional derivative)
is the default here, because LAMMPS's default ``quadratic`` search tests the
energy and stops with "linesearch alpha is zero" short of 1e-6 (docs/model.md);
the benchmark reports both.
"""

from __future__ import annotations

import ctypes
import os
import sys

import numpy as np

ADHESION_PREFACTOR = 2.0 ** (8.0 / 3.0) / 3.0
WALL_CUTOFF = 50.0


def _load():
    # The mpi extra installs MPICH into the venv's lib/, which is not on the
    # loader's path: load it globally first so liblammps finds libmpi.so.12.
    for name in ("libmpi.so.12", "libmpi.so"):
        path = os.path.join(sys.prefix, "lib", name)
        if os.path.exists(path):
            ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
            break
    from lammps import lammps

    return lammps


def available():
    """(True, version) when LAMMPS loads with the styles needed, else (False, why)."""
    try:
        lammps = _load()
        lmp = lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    except Exception as err:  # ImportError, OSError from the loader, ...
        return False, f"LAMMPS not usable here ({type(err).__name__}: {err})"
    try:
        missing = [f"{c} {s}" for c, s in (("fix", "wall/lepton"), ("dihedral", "harmonic"),
                                           ("bond", "harmonic"))
                   if not lmp.has_style(c, s)]
        if missing:
            return False, f"LAMMPS lacks {', '.join(missing)}"
        return True, str(lmp.version())
    finally:
        lmp.close()


def hinge_dihedrals(mesh):
    """(E, 4) atoms i, j, k, l of each hinge: j-k the shared edge, i and l the
    opposite corners of its two triangles."""
    faces = np.asarray(mesh.faces)
    out = []
    for a, b in np.asarray(mesh.hinges).tolist():
        fa, fb = faces[a].tolist(), faces[b].tolist()
        shared = [v for v in fa if v in fb]
        i = next(v for v in fa if v not in shared)
        lo = next(v for v in fb if v not in shared)
        out.append((i, shared[0], shared[1], lo))
    return np.asarray(out, dtype=np.int64)


class LammpsShell:
    """One LAMMPS instance holding the shell; constants can be changed in place."""

    def __init__(self, mesh, C_s, C_b, eps=1.0, line="forcezero"):
        lammps = _load()
        self.mesh = mesh
        self.n = int(mesh.n_beads)
        self.lmp = lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
        rest = np.asarray(mesh.rest_lengths, dtype=np.float64)
        # One bond type per distinct rest length (to 1e-12 relative).
        order = np.argsort(rest)
        types = np.zeros(len(rest), dtype=np.int64)
        t, ref = 0, None
        self.type_lengths = []
        for e in order:
            if ref is None or abs(rest[e] / ref - 1) > 1e-12:
                t, ref = t + 1, rest[e]
                self.type_lengths.append([])
            types[e] = t
            self.type_lengths[-1].append(rest[e])
        self.type_lengths = np.array([np.mean(v) for v in self.type_lengths])
        self.bond_types = types
        dihedrals = hinge_dihedrals(mesh)
        x = np.asarray(mesh.rest_positions, dtype=np.float64)
        x = x - [0, 0, x[:, 2].min() - 1.2]
        path = os.path.join(os.environ.get("TMPDIR", "/tmp"), f"shell_{os.getpid()}_{self.n}.data")
        edges = np.asarray(mesh.edges)
        with open(path, "w") as f:
            f.write(f"shell\n\n{self.n} atoms\n{len(edges)} bonds\n{len(dihedrals)} dihedrals\n"
                    f"1 atom types\n{len(self.type_lengths)} bond types\n1 dihedral types\n\n"
                    "-20 20 xlo xhi\n-20 20 ylo yhi\n-1 40 zlo zhi\n\nMasses\n\n1 1.0\n\nAtoms\n\n")
            f.writelines(f"{i + 1} 1 1 {p[0]:.17g} {p[1]:.17g} {p[2]:.17g}\n" for i, p in enumerate(x))
            f.write("\nBonds\n\n")
            f.writelines(f"{n + 1} {types[n]} {a + 1} {b + 1}\n" for n, (a, b) in enumerate(edges))
            f.write("\nDihedrals\n\n")
            f.writelines(f"{n + 1} 1 {i + 1} {j + 1} {k + 1} {lo + 1}\n"
                         for n, (i, j, k, lo) in enumerate(dihedrals))
        cmds = [
            "units lj", "atom_style molecular", "boundary f f f", "atom_modify map array sort 0 0",
            "bond_style harmonic", "dihedral_style harmonic", "pair_style zero 1.0",
            "special_bonds lj/coul 1.0 1.0 1.0",
            f"read_data {path}", "pair_coeff * *", "comm_modify cutoff 4.0",
            "neighbor 0.5 bin", "neigh_modify every 1000000 delay 0 check no",
            "thermo_style custom step pe ebond edihed", "thermo_modify norm no", "thermo 0",
        ]
        for c in cmds:
            self.lmp.command(c)
        os.remove(path)
        self.line = line
        self.set_params(C_s, C_b, eps)

    def set_params(self, C_s, C_b, eps=1.0):
        """Change the constants (bond and dihedral coefficients, wall amplitude)."""
        self.C_s, self.C_b, self.eps = float(C_s), float(C_b), float(eps)
        for t, L0 in enumerate(self.type_lengths, start=1):
            self.lmp.command(f"bond_coeff {t} {self.C_s / (2 * L0 * L0):.17g} {L0:.17g}")
        self.lmp.command(f"dihedral_coeff 1 {self.C_b:.17g} 1 1")
        amp = ADHESION_PREFACTOR * self.eps
        try:
            self.lmp.command("unfix wall")
        except Exception:
            pass
        self.lmp.command(f'fix wall all wall/lepton zlo 0.0 "{amp:.17g}*(r^(-12)-r^(-3))" {WALL_CUTOFF}')
        self.lmp.command("fix_modify wall energy yes")
        self.shift = self.n * amp * (WALL_CUTOFF ** -12 - WALL_CUTOFF ** -3)

    def set_positions(self, x):
        x = np.ascontiguousarray(np.asarray(x, dtype=np.float64).reshape(-1))
        self.lmp.scatter_atoms("x", 1, 3, (ctypes.c_double * x.size)(*x))

    def positions(self):
        return np.ctypeslib.as_array(self.lmp.gather_atoms("x", 1, 3)).reshape(self.n, 3).copy()

    def energies(self, x):
        """{"E_s", "E_b", "W", "E_tot"} of configuration x (N, 3) as LAMMPS computes them."""
        self.set_positions(x)
        self.lmp.command("run 0 post no")
        return self._read()

    def _read(self):
        e_s = self.lmp.get_thermo("ebond")
        e_b = self.lmp.get_thermo("edihed")
        w = self.lmp.extract_fix("wall", 0, 0) + self.shift
        return {"E_s": e_s, "E_b": e_b, "W": w, "E_tot": e_s + e_b + w}

    def minimize(self, x0, tol=1e-6, max_iterations=20000, dmax=0.01):
        """Relax from x0 with min_style cg to max |F component| <= tol.
        Returns {x, E_tot (with the wall shift), iterations, energies}."""
        self.set_positions(x0)
        for c in ("reset_timestep 0", "min_style cg",
                  f"min_modify norm inf line {self.line} dmax {dmax}",
                  f"minimize 0.0 {tol:.17g} {max_iterations} {20 * max_iterations}"):
            self.lmp.command(c)
        iterations = int(self.lmp.get_thermo("step"))
        e = self._read()
        return dict(x=self.positions(), E_tot=e["E_tot"], energies=e, iterations=iterations)

    def close(self):
        self.lmp.close()
