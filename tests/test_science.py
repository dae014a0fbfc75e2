"""The science, not only the code: the package's headline results against truths
computed without it.

* C_b* at C_s = 300 on the paper's mesh against the paper's "about 5", and the
  crossing of the two branches re-evaluated with the NumPy reference
  (tests/reference.py) instead of the package's energy.
* Figure 2's points (b) and (c): the package's minimum against an independent
  relaxation, the plain-NumPy energy and gradient (tests/numpy_model.py)
  minimised by SciPy (tests/scipy_reference.py), from the same start.
* The coexistence range at C_s = 300 from "down" and "up" branches relaxed
  by SciPy, point by point, against the package's branch_study.
* Reissner's stiffness: the package's formula against the textbook one written
  out here with the triangulated-network mapping (Seung and Nelson), and the
  stiffness the package's compression fits against it, with the forces
  re-read from the walls' energy in the NumPy reference.
* The scaling laws of eqs. (6) and (7): the committed study's fits recomputed
  from its own per-state records, and the paper's exponents tested against
  them (a test on committed data, not a recomputation of the study).

Every expected value comes from the reference, SciPy, the paper or a
textbook formula; each band says where it comes from.
"""

from __future__ import annotations

import json
import math
import pathlib

import numpy as np
import pytest

import adhesive_shell as a
import reference as ref
import scipy_reference
from adhesive_shell.observables import classify
from numpy_model import NumpyShell

ROOT = pathlib.Path(__file__).resolve().parents[1]
TOL = 1e-6  # the package's float64 convergence test, max |grad E| (eps/sigma)


@pytest.fixture(scope="module")
def paper_mesh():
    return a.icosphere(9, 0.75)


def rest_height(mesh) -> float:
    """Height of the undeformed mesh as oriented, from its rest positions."""
    z = np.asarray(mesh.rest_positions, dtype=np.float64)[:, 2]
    return float(z.max() - z.min())


def indentation_over_R(x, mesh) -> float:
    """H/R = (rest height - (z_max - z_min)) / R, written out (docs/model.md)."""
    z = np.asarray(x, dtype=np.float64)[:, 2]
    return (rest_height(mesh) - (z.max() - z.min())) / float(np.asarray(mesh.radius))


def e_tot_reference(x, mesh, C_s, C_b) -> float:
    return sum(ref.energies(np.asarray(x, dtype=np.float64), mesh, C_s, C_b).values())


# ------------------------------------------------------------------ C_b* at C_s = 300

#: The local C_b axis: 4.0 to 5.25 in the full study's step 0.25 (the committed
#: study runs 2:12:0.25). Why it gives the full grid's branches: "down" starts
#: from the sphere at the largest C_b and each smaller C_b from the previous
#: minimum; at C_s = 300 the shell is a disc from C_b = 12 down to 4.25, so
#: starting the disc at 5.25 reaches the same disc minima (asserted below
#: against the committed full-grid branches). "up" takes, at each C_b, the
#: lower buckled of two continuations: one from "down"'s last state and one
#: from a fresh relaxation at the smallest C_b; at 4.0 the fresh start is the
#: deep ring (H/R = 0.20) that the full grid's "up" also follows (adhesive_shell.sweep's
#: docstring: "down" snaps at 4.0 into a shallow ring, which a grid starting
#: there must not follow). 5.25 is above the crossing (4.97) and inside the
#: coexistence range [4.25, 5.5] of the full grid.
CB_LOCAL = np.round(np.arange(4.0, 5.2501, 0.25), 6)
#: The paper's C_b* at C_s = 300, "about 5" (Figure 4 and its text).
PAPER_CB_STAR = 5.0


@pytest.fixture(scope="module")
def branches_cs300(paper_mesh):
    from adhesive_shell.sweep import branch_study

    return branch_study([300.0], CB_LOCAL, paper_mesh, keep_positions=True, progress=False)


@pytest.fixture(scope="module")
def unchecked_branches_cs300(paper_mesh):
    """The same row without the minimum check: the SciPy reference of
    test_coexistence_at_cs300_from_scipy_branches writes out the continuation
    protocol without it (tests/test_minima.py tests the check)."""
    from adhesive_shell.sweep import branch_study

    return branch_study([300.0], CB_LOCAL, paper_mesh, keep_positions=True, progress=False,
                        check_minima=False)


def test_cb_star_at_cs300_is_the_papers_and_the_reference_energies_cross_there(
        branches_cs300, paper_mesh):
    """C_b* at C_s = 300 on the paper's mesh.

    Band against the paper: the paper gives one significant figure ("about
    5"), so its value lies in [4.5, 5.5]; ours carries the error of locating
    the crossing by linear interpolation on a 0.25 grid, bounded here by the
    distance to the crossing of a cubic through four grid points of each
    branch (asserted < 0.05), and the solver's tolerance, whose effect on
    E_tot (< 1e-9 eps, the energy gap of two states within max |grad E| <=
    1e-6 of one minimum, measured in test_figure2_point_is_scipys_minimum)
    moves C_b* by < 1e-9 / |d(dE)/dC_b| ~ 3e-10: |C_b* - 5| <= 0.5 + 0.05.

    Independent crossing: the four states on either side of C_b* (down and up
    at the grid points j, j + 1 around it) are re-evaluated with the NumPy
    reference energy at their C_b, and checked to be stationary with the
    NumPy gradient; E_down - E_up must change sign between them, from + (the
    buckled ring lower) below C_b* to - above it, and the linear crossing of
    the reference energies must be the package's C_b*. Measured: C_b* =
    4.974 (linear), 4.972 (cubic); E_down - E_up = +0.897 eps at C_b = 4.75,
    -0.104 at 5.0.
    """
    study = branches_cs300
    down, up = study["down"], study["up"]
    cb = np.asarray(study["C_b"])
    assert down["converged"].all() and up["converged"].all()
    t = study["transitions"][0]
    assert t["discontinuous"] and t["cb_star"] is not None, t["reason"]
    cb_star = float(t["cb_star"])

    # The local grid's branches are the committed full-grid ones (docs/results,
    # C_b = 2:12:0.25, written by `adhesive-shell reproduce`) at every shared C_b.
    with np.load(ROOT / "docs" / "results" / "down.npz") as full_down, \
            np.load(ROOT / "docs" / "results" / "up.npz") as full_up:
        row = int(np.flatnonzero(full_down["C_s"] == 300.0)[0])
        cols = [int(np.flatnonzero(np.isclose(full_down["C_b"], c))[0]) for c in cb]
        np.testing.assert_allclose(down["E_tot"][0], full_down["E_tot"][row, cols], rtol=1e-9)
        np.testing.assert_allclose(up["E_tot"][0], full_up["E_tot"][row, cols], rtol=1e-9)
        assert list(up["shape_class"][0]) == list(full_up["shape_class"][row, cols])

    # Against the paper.
    assert abs(cb_star - PAPER_CB_STAR) <= 0.5 + 0.05, cb_star

    # The reference energies of every state on both branches at its own C_b.
    e_down = np.array([e_tot_reference(down.positions[0, k], paper_mesh, 300.0, c)
                       for k, c in enumerate(cb)])
    e_up = np.array([e_tot_reference(up.positions[0, k], paper_mesh, 300.0, c)
                     for k, c in enumerate(cb)])
    np.testing.assert_allclose(e_down, down["E_tot"][0], rtol=1e-10)
    np.testing.assert_allclose(e_up, up["E_tot"][0], rtol=1e-10)
    d_e = e_down - e_up
    j = int(np.searchsorted(cb, cb_star)) - 1
    assert 0 <= j < len(cb) - 1 and cb[j] < cb_star < cb[j + 1]
    assert d_e[j] > 0 > d_e[j + 1], (cb[j], d_e[j], cb[j + 1], d_e[j + 1])
    linear = cb[j] - d_e[j] * (cb[j + 1] - cb[j]) / (d_e[j + 1] - d_e[j])
    assert abs(linear - cb_star) < 1e-8, (linear, cb_star)
    # The interpolation error: a cubic through four grid points around the crossing.
    k = slice(max(j - 1, 0), max(j - 1, 0) + 4)
    roots = np.roots(np.polyfit(cb[k], d_e[k], 3))
    roots = roots[np.isreal(roots)].real
    roots = roots[(roots > cb[j]) & (roots < cb[j + 1])]
    assert len(roots) == 1 and abs(roots[0] - cb_star) < 0.05, (roots, cb_star)

    # The states on either side are minima of the reference model's energy
    # (stationary by the NumPy gradient) and are the two branches of the paper:
    # an unbuckled disc (down) and a buckled ring (up), the ring much deeper.
    shell = NumpyShell(paper_mesh, 300.0, 1.0)
    for kk in (j, j + 1):
        shell.C_b = float(cb[kk])
        for branch in (down, up):
            _, g = shell.value_and_grad(branch.positions[0, kk].reshape(-1))
            assert np.max(np.abs(g)) <= TOL * (1 + 1e-3), (kk, np.max(np.abs(g)))
        assert classify(down.positions[0, kk], paper_mesh)[0] == "b"
        assert classify(up.positions[0, kk], paper_mesh)[0] == "c"
        assert (indentation_over_R(up.positions[0, kk], paper_mesh)
                - indentation_over_R(down.positions[0, kk], paper_mesh)) > 0.05


# ------------------------------------------------------------------ Figure 2 against SciPy

def align_about_z(x, target):
    """``x`` (N, 3) turned about z and shifted in x, y onto ``target``
    (least squares, the model's zero modes), and the rotation matrix used."""
    x = np.asarray(x, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    cx, ct = x[:, :2].mean(axis=0), target[:, :2].mean(axis=0)
    p, q = x[:, :2] - cx, target[:, :2] - ct
    phi = math.atan2(float(np.sum(p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0])),
                     float(np.sum(p[:, 0] * q[:, 0] + p[:, 1] * q[:, 1])))
    rot = np.array([[math.cos(phi), -math.sin(phi), 0.0], [math.sin(phi), math.cos(phi), 0.0],
                    [0.0, 0.0, 1.0]])
    out = x @ rot.T
    out[:, :2] += ct - cx @ rot[:2, :2].T
    return out, rot


@pytest.mark.parametrize("label, C_s, C_b, paper_class", [
    ("(a)", 1000.0, 1000.0, "a"), ("(b)", 150.0, 9.0, "b"), ("(c)", 150.0, 2.0, "c")])
def test_figure2_point_is_scipys_minimum(paper_mesh, label, C_s, C_b, paper_class):
    """The package's relaxation at a Figure 2 point and SciPy's (NumPy energy
    and hand-written gradient, L-BFGS-B then Newton steps) from the same start
    ``initial_positions(mesh, seed=0)``, both to max |grad E| <= 1e-6, reach
    the same minimum: E_tot equal within the band that the residual gradients
    allow, and the paper's shape class for both shapes.

    Band: for two points x_a, x_b near one minimum the trapezoid rule gives
    E_b - E_a = (g_a + g_b) . (x_b - x_a) / 2 up to third order in
    |x_b - x_a|, so |E_b - E_a| <= (|g_a| + |g_b|) |x_b - x_a| / 2 with the
    gradients and the distance measured (Euclidean norms, SciPy's shape first
    turned about z and shifted onto the package's: those are zero modes); a
    factor 2 covers the third-order term, and 1e-12 |E| the round-off of
    summing E over 812 beads.

    Measured: |E_pkg - E_scipy| = 2e-10 eps at (b) and at (c), against bands
    of 2e-9 and 2e-5. Bead positions are not compared: at (c) the aligned
    shapes differ by up to 0.055 sigma (Euclidean 1.1 sigma over all beads) at
    equal E_tot while H/R agrees to 1.4e-7: the beads slide along a
    near-zero mode of the ring shape, which also makes that band wide.

    Point (d) has several nearby minima and is compared by class only
    (next test).
    """
    p = a.Params.create(C_s, C_b)
    r = a.relax(p, paper_mesh, seed=0)
    assert bool(r.converged) and float(r.max_grad) <= TOL
    x_pkg = np.asarray(r.positions, dtype=np.float64)
    start = a.initial_positions(paper_mesh, seed=0)
    sp = scipy_reference.relax(paper_mesh, C_s, C_b, start, tol=TOL)
    assert sp["converged"] and sp["max_grad"] <= TOL, sp
    shell = NumpyShell(paper_mesh, C_s, C_b)
    e_pkg_numpy, g_pkg = shell.value_and_grad(x_pkg.reshape(-1))
    assert np.max(np.abs(g_pkg)) <= TOL * (1 + 1e-3)  # the package's minimum, by NumPy's gradient
    # The package's E_tot is the reference energy of its shape.
    assert abs(float(r.E_tot) - e_tot_reference(x_pkg, paper_mesh, C_s, C_b)) <= \
        1e-10 * abs(float(r.E_tot))
    x_sp, rot = align_about_z(sp["x"], x_pkg)
    g_sp = sp["grad"] @ rot.T
    gap = float(np.linalg.norm(x_sp - x_pkg))
    band = (np.linalg.norm(g_pkg) + np.linalg.norm(g_sp)) * gap + 1e-12 * abs(sp["E_tot"])
    assert abs(float(r.E_tot) - sp["E_tot"]) <= band, (float(r.E_tot), sp["E_tot"], band)
    assert a.observe(r, paper_mesh)["shape_class"] == paper_class
    assert classify(sp["x"], paper_mesh)[0] == paper_class


def test_figure2_point_d_is_a_polygon_for_both_solvers(paper_mesh):
    """Point (d) (100, 1.1): a soft shell with several polygonal minima within
    1% of each other in E_tot (docs/paper.md, Figure 2). From the same start
    the package and SciPy land in different ones (measured: E_tot -463.7669
    and -463.6811, both with 3 ridges), so only the class is compared: both
    converged to max |grad E| <= 1e-6 and both polygons, the paper's class
    (d). (The paper shows 4 ridges; the face-down mesh folds into 3, a
    documented difference: docs/paper.md.)"""
    p = a.Params.create(100.0, 1.1)
    r = a.relax(p, paper_mesh, seed=0)
    assert bool(r.converged) and float(r.max_grad) <= TOL
    sp = scipy_reference.relax(paper_mesh, 100.0, 1.1, a.initial_positions(paper_mesh, seed=0),
                               tol=TOL)
    assert sp["converged"] and sp["max_grad"] <= TOL, sp["max_grad"]
    assert a.observe(r, paper_mesh)["shape_class"] == "d"
    assert classify(sp["x"], paper_mesh)[0] == "d"


# ------------------------------------------------------------------ Reissner's stiffness

def network_shell(C_s, C_b, L0, mapping="seung-nelson", nu=None):
    """(E h, h, nu): the 2D Young's modulus Y = E h, the thickness and the
    Poisson ratio of the continuum shell the triangulated network maps to.

    Mapping "seung-nelson" (H. S. Seung and D. R. Nelson, Phys. Rev. A 38,
    1005 (1988)): springs (k_sp / 2)(L - L0)^2 on a triangular lattice give
    Y = 2 k_sp / sqrt(3) and Poisson ratio 1/3; here k_sp = C_s / L0^2
    (eq. 1). Bending kappa_t sum (1 - n_a . n_b) gives kappa = sqrt(3)
    kappa_t / 2; eq. 2's (C_b / 2)|n_a - n_b|^2 is C_b (1 - n_a . n_b), so
    kappa_t = C_b. "paper": Y = C_s / L0^2, kappa = C_b, with any Poisson
    ratio ``nu``. The thickness follows from Y = E h and kappa = E h^3 /
    (12 (1 - nu^2)): h = sqrt(12 (1 - nu^2) kappa / Y).
    """
    if mapping == "seung-nelson":
        Y, kappa, nu = 2 * C_s / (math.sqrt(3) * L0 ** 2), math.sqrt(3) * C_b / 2, 1 / 3
    else:
        Y, kappa = C_s / L0 ** 2, C_b
    return Y, math.sqrt(12 * (1 - nu ** 2) * kappa / Y), nu


def textbook_two_plate_stiffness(C_s, C_b, L0, R, mapping="seung-nelson", nu=None):
    """Reissner's point-load stiffness of a thin spherical shell,
    F = 4 E h^2 d / (R sqrt(3 (1 - nu^2))) for one contact indented by d
    (E. Reissner, J. Math. Phys. 25, 80 (1946); L. D. Landau and E. M.
    Lifshitz, Theory of Elasticity, section 15), with E, h, nu of the network
    (:func:`network_shell`); between two plates H = 2 d, so k = F / H."""
    Y, h, nu = network_shell(C_s, C_b, L0, mapping, nu)
    E = Y / h
    k_one_contact = 4 * E * h ** 2 / (R * math.sqrt(3 * (1 - nu ** 2)))
    return k_one_contact / 2


@pytest.mark.parametrize("C_s, C_b", [(1000.0, 50.0), (300.0, 5.0), (2000.0, 20.0)])
def test_reissner_stiffness_is_the_textbook_formula(paper_mesh, C_s, C_b):
    """``compress.reissner_stiffness`` is Reissner's thin-shell stiffness with
    the network's Y, kappa and nu (both mappings the package's docstring names;
    nu drops out of the product sqrt(kappa Y), so any nu gives the same k),
    and equals sqrt(2) Y h / R with the paper's Y = C_s / L0^2 and h, as
    compress's docstring says. The paper's effective thickness
    h = (8 C_b L0^2 / C_s)^(1/2) (``observables.effective_thickness``) is
    the Seung-Nelson network's textbook thickness exactly (12 (1 - 1/9)
    (sqrt(3) / 2) (sqrt(3) / 2) = 8)."""
    from adhesive_shell.compress import reissner_stiffness
    from adhesive_shell.observables import effective_thickness

    L0 = ref.mean_spring_length(paper_mesh.faces, paper_mesh.rest_positions)
    assert abs(L0 - paper_mesh.mean_spring_length) <= 1e-12 * L0
    got = float(reissner_stiffness(C_s, C_b, paper_mesh.mean_spring_length, 0.75))
    for mapping, nu in (("seung-nelson", None), ("paper", 0.3), ("paper", 0.5)):
        want = textbook_two_plate_stiffness(C_s, C_b, L0, 0.75, mapping, nu)
        assert got == pytest.approx(want, rel=1e-12), (mapping, nu)
    h = float(effective_thickness(C_s, C_b, paper_mesh.mean_spring_length))
    assert h == pytest.approx(network_shell(C_s, C_b, L0)[1], rel=1e-12)
    assert got == pytest.approx(math.sqrt(2) * (C_s / L0 ** 2) * h / 0.75, rel=1e-12)


def test_small_indentation_stiffness_is_reissners(paper_mesh):
    """The shell pressed between floor and plate (``compress``, paper's mesh,
    C_s = 1000, C_b = 50: h/R = 0.084), 6 plate steps to a travel of 0.15 R.
    The force on the plate is re-read from the positions with the reference's
    wall energy (central differences in the plate height) and balanced by the
    floor's; H from the positions; the slope of F against H over H < 2h
    (each contact indented by less than h, Reissner's regime) is fitted here
    and compared with the textbook stiffness.

    Band 10%: Reissner's law is the leading order for a thin shell under a
    point load; corrections are of relative order h/R (0.084 here) and d/h,
    and the walls press over a finite contact patch, not a point. Measured:
    k / k_R = 0.950 over the 6 steps (H/h = 0.08 ... 1.36).
    """
    from adhesive_shell.compress import compress

    C_s, C_b = 1000.0, 50.0
    c = compress(C_s, C_b, paper_mesh, steps=6, max_indentation=0.15, keep_positions=True)
    assert c.converged.all()
    x = np.asarray(c.positions, dtype=np.float64)
    L0 = ref.mean_spring_length(paper_mesh.faces, paper_mesh.rest_positions)
    h = math.sqrt(8 * C_b * L0 ** 2 / C_s)  # docs/model.md, effective thickness
    H = np.array([indentation_over_R(xi, paper_mesh) * 0.75 for xi in x])
    np.testing.assert_allclose(c.indentation, H, rtol=1e-12, atol=1e-15)
    eps_w, sig_w, step = 1.0, 0.1, 1e-6  # compress's default walls
    force, floor = [], []
    for xi, hk in zip(x, c.plate_height):
        z = xi[:, 2]
        force.append(-(ref.wall_energy(hk + step - z, eps_w, sig_w)
                       - ref.wall_energy(hk - step - z, eps_w, sig_w)) / (2 * step))
        floor.append(-(ref.wall_energy(z + step, eps_w, sig_w)
                       - ref.wall_energy(z - step, eps_w, sig_w)) / (2 * step))
    force, floor = np.array(force), np.array(floor)
    np.testing.assert_allclose(c.force, force, rtol=1e-6)
    # Newton's third law on the shell: floor and plate forces balance to the
    # residual gradient, |sum_i dE/dz_i| <= N tol.
    assert np.all(np.abs(force - floor) <= paper_mesh.n_beads * TOL)
    sel = H < 2 * h
    assert sel.sum() >= 4
    k = np.polyfit(H[sel], force[sel], 1)[0]
    k_R = textbook_two_plate_stiffness(C_s, C_b, L0, 0.75)
    assert abs(k / k_R - 1) <= 0.10, (k, k_R, k / k_R)
    assert c.linear_stiffness["k"] == pytest.approx(k, rel=1e-6)


# ------------------------------------------------------------------ scaling laws, eqs. 6 and 7

SCALING = json.loads((ROOT / "studies" / "scaling" / "scaling.json").read_text())
LAWS = {  # name in scaling.json -> (records, x key, y key)
    "d vs (C_b L0^2/C_s)^(1/4) R^(1/2) [class b]": ("discs", "x_d", "d"),
    "d_rim vs (C_b L0^2/C_s)^(1/4) R^(1/2) [class b]": ("discs", "x_d", "d_rim"),
    "w vs (C_b L0^2/C_s)^(1/4) R^(1/2) [class c]": ("rings", "x_d", "w"),
    "r vs (H R)^(1/2) [class c]": ("rings", "x_r", "r"),
}


def test_committed_scaling_fits_follow_from_their_records(paper_mesh):
    """Committed data (studies/scaling/scaling.json, written by
    studies/scaling/run.py; not recomputed here): every state's x_d is
    (C_b L0^2 / C_s)^(1/4) R^(1/2) and x_r = (H R)^(1/2) from its constants
    and H, and each law's slope and standard error are the least-squares fit
    of log y on log x over the records (scipy.stats.linregress, not the
    study's np.polyfit)."""
    from scipy.stats import linregress

    L0 = ref.mean_spring_length(paper_mesh.faces, paper_mesh.rest_positions)
    for rec in SCALING["discs"] + SCALING["rings"]:
        x_d = (rec["C_b"] * L0 ** 2 / rec["C_s"]) ** 0.25 * 0.75 ** 0.5
        assert rec["x_d"] == pytest.approx(x_d, rel=1e-12)
    for rec in SCALING["rings"]:
        assert rec["x_r"] == pytest.approx(math.sqrt(rec["H"] * 0.75), rel=1e-12)
    for name, (kind, xk, yk) in LAWS.items():
        recs = SCALING[kind]
        fit = linregress(np.log([r[xk] for r in recs]), np.log([r[yk] for r in recs]))
        slope, _, stderr = SCALING["fits"][name]
        assert slope == pytest.approx(fit.slope, rel=1e-9, abs=1e-12), name
        assert stderr == pytest.approx(fit.stderr, rel=1e-9), name


_NOT_SEEN = ("documented finding (docs/findings.md, Scaling laws): eq. (6) is not seen on the "
             "paper's mesh; the z^-3 attraction reaches the whole shell (R = 0.75 sigma), so "
             "the contact is not the localised force the paper's argument assumes")


@pytest.mark.parametrize("name", [
    pytest.param("d vs (C_b L0^2/C_s)^(1/4) R^(1/2) [class b]",
                 marks=pytest.mark.xfail(strict=True, reason=_NOT_SEEN + " (0.008 +- 0.026)")),
    pytest.param("d_rim vs (C_b L0^2/C_s)^(1/4) R^(1/2) [class b]",
                 marks=pytest.mark.xfail(strict=True, reason=_NOT_SEEN + " (0.205 +- 0.037)")),
    "w vs (C_b L0^2/C_s)^(1/4) R^(1/2) [class c]",
    pytest.param("r vs (H R)^(1/2) [class c]", marks=pytest.mark.xfail(
        strict=True, reason="committed fit 0.905 +- 0.025 puts the paper's exponent 1 at 3.8 "
        "standard errors; docs/findings.md calls the law 'holds' (slope 0.9)")),
])
def test_paper_exponent_within_committed_fit(name):
    """The paper's exponent (1 for every law: eq. (6) d ~ x_d, eq. (7)'s
    w ~ x_d and r ~ (H R)^(1/2)) lies within 3 standard errors of the
    committed study's fitted log-log slope (studies/scaling/scaling.json:
    committed data, not recomputed). Where it does not, the test is an
    expected failure naming the finding; it starts passing (and, strict,
    failing as an XPASS) if a rerun of the study agrees with the paper."""
    slope, _, stderr = SCALING["fits"][name]
    assert math.isfinite(slope) and math.isfinite(stderr) and stderr > 0
    assert abs(slope - 1.0) <= 3 * stderr, (slope, stderr)


# ------------------------------------------------------------------ coexistence from SciPy's branches

def _reference_branch(mesh, C_s, cb_order, x_start):
    """A continuation computed with SciPy (tests/scipy_reference.py): each C_b
    of ``cb_order`` relaxed from the previous one's minimum, the first from
    ``x_start``. Returns one dict per C_b (in ``cb_order``): x, E_tot, grad,
    converged, shape_class (adhesive_shell.observables.classify, the
    observable's definition) and H/R (indentation_over_R, written out)."""
    states, x = [], x_start
    for c in cb_order:
        r = scipy_reference.relax(mesh, C_s, float(c), x, tol=TOL)
        r["shape_class"] = classify(r["x"], mesh)[0]
        r["H_over_R"] = indentation_over_R(r["x"], mesh)
        states.append(r)
        x = r["x"]
    return states


def test_coexistence_at_cs300_from_scipy_branches(unchecked_branches_cs300, paper_mesh):
    """The coexistence range of the row C_s = 300 on CB_LOCAL (4.0:5.25:0.25,
    the paper's mesh) from branches computed by SciPy, not by the package's
    solver, against branch_study's ``transitions[0]["coexistence"]``.

    The reference follows the protocols of adhesive_shell.sweep
    (docs/guide/phase-diagrams.md) with scipy_reference.relax at every point,
    from the package's documented start ``initial_positions(mesh, seed=0)``
    (an initial condition, not a result):

    * "down": that start at the largest C_b, then down the grid, each
      relaxation from the previous minimum;
    * "up": two continuations up the grid, one from the reference "down"'s
      state at the smallest C_b and one from a fresh relaxation there (from
      the same start); at each C_b the branch is the converged buckled one
      (class c/d) of the two, the lower E_tot if both or neither are
      (the rule written out here, as the protocol documents it).

    Coexistence (written out, the definition of adhesive_shell.transition):
    both converged, one class a/b and the other c/d, H/R differing by more
    than 1e-3; the range is [min, max] of those C_b. Asserted: the same grid
    points (not only the same ends) for both solvers, non-empty, the same
    shape class on each branch at every C_b, and the same winner of the two
    "up" continuations (``data["start"]``).

    E_tot band at each grid point where both solvers are in the same class
    (test_figure2_point_is_scipys_minimum's): two points near one minimum
    differ by |dE| <= (|g_a| + |g_b|) |x_a - x_b| / 2 to second order, times
    2 for the third-order term, plus 1e-12 |E| for round-off, with the
    gradients (NumPy's, for both) and the distance measured after turning
    SciPy's shape about z onto the package's (zero modes).

    Measured (2 cores: 27-31 s for the 19 SciPy relaxations, 14 s for the
    shared branch_study fixture): coexistence (4.25, 5.25) for both, at
    4.25, 4.5, 4.75, 5.0, 5.25 (the full grid's is (4.25, 5.5); this grid
    stops at 5.25); classes down c b b b b b (the disc snaps into the
    shallow ring at 4.0), up c c c c c c, every "up" point from the fresh
    start (the deep ring) for both; |E_pkg - E_scipy| <= 5.3e-11 eps on
    "down" (bands 8e-10 to 1.3e-9) and <= 9.8e-11 on "up" (bands 1.8e-4 to
    3.6e-4: the ring's beads slide along a near-zero mode, so the aligned
    shapes are further apart, as at Figure 2's point (c)).
    """
    study = unchecked_branches_cs300
    cb = np.asarray(study["C_b"], dtype=float)
    C_s = float(study["C_s"][0])
    x0 = a.initial_positions(paper_mesh, seed=0)

    down_ref = _reference_branch(paper_mesh, C_s, cb[::-1], x0)[::-1]  # back to increasing C_b
    fresh = scipy_reference.relax(paper_mesh, C_s, float(cb[0]), x0, tol=TOL)
    up_from_down = _reference_branch(paper_mesh, C_s, cb, down_ref[0]["x"])
    up_from_fresh = _reference_branch(paper_mesh, C_s, cb, fresh["x"])

    def rank(s):
        return 2 * int(s["converged"] and s["shape_class"] in "cd") + int(s["converged"])

    use_fresh = [rank(f) > rank(d) or (rank(f) == rank(d) and f["E_tot"] < d["E_tot"])
                 for d, f in zip(up_from_down, up_from_fresh)]
    up_ref = [f if u else d for d, f, u in zip(up_from_down, up_from_fresh, use_fresh)]
    assert all(s["converged"] for s in down_ref + up_ref), \
        [(s["max_grad"], s["message"]) for s in down_ref + up_ref]

    def coexisting(down_classes, up_classes, down_h, up_h, converged):
        out = []
        for k in range(len(cb)):
            d, u = down_classes[k], up_classes[k]
            by_class = (d in "ab" and u in "cd") or (d in "cd" and u in "ab")
            if converged[k] and by_class and abs(up_h[k] - down_h[k]) > 1e-3:
                out.append(float(cb[k]))
        return out

    ref_points = coexisting([s["shape_class"] for s in down_ref], [s["shape_class"] for s in up_ref],
                            [s["H_over_R"] for s in down_ref], [s["H_over_R"] for s in up_ref],
                            [True] * len(cb))
    down, up = study["down"], study["up"]
    pkg_points = coexisting(list(down["shape_class"][0]), list(up["shape_class"][0]),
                            down["H_over_R"][0], up["H_over_R"][0],
                            down["converged"][0] & up["converged"][0])
    coexistence = study["transitions"][0]["coexistence"]
    assert ref_points, "the SciPy branches do not coexist anywhere on the grid"
    assert pkg_points == ref_points, (pkg_points, ref_points)
    assert coexistence == (min(ref_points), max(ref_points)), (coexistence, ref_points)
    assert [s["shape_class"] for s in down_ref] == list(down["shape_class"][0])
    assert [s["shape_class"] for s in up_ref] == list(up["shape_class"][0])
    assert ["fresh" if u else "down" for u in use_fresh] == list(up["start"][0])

    compared = []
    for name, pkg, ref_states in (("down", down, down_ref), ("up", up, up_ref)):
        for k, c in enumerate(cb):
            s = ref_states[k]
            if s["shape_class"] != pkg["shape_class"][0, k]:
                continue
            x_pkg = np.asarray(pkg.positions[0, k], dtype=np.float64)
            _, g_pkg = NumpyShell(paper_mesh, C_s, float(c)).value_and_grad(x_pkg.reshape(-1))
            x_sp, rot = align_about_z(s["x"], x_pkg)
            gap = float(np.linalg.norm(x_sp - x_pkg))
            band = ((np.linalg.norm(g_pkg) + np.linalg.norm(s["grad"] @ rot.T)) * gap
                    + 1e-12 * abs(s["E_tot"]))
            e_pkg = float(pkg["E_tot"][0, k])
            compared.append((name, float(c), e_pkg, s["E_tot"], band))
            assert abs(e_pkg - s["E_tot"]) <= band, compared[-1]
    print("coexistence", pkg_points, ref_points)
    for name, c, e_pkg, e_sp, band in compared:
        print(f"{name:4s} C_b={c:.2f} E_pkg={e_pkg:.10f} E_scipy={e_sp:.10f} "
              f"|dE|={abs(e_pkg - e_sp):.2e} band={band:.2e}")
