"""Fits to data from another forward model: the target shell is relaxed with
the plain-NumPy model and SciPy (tests/scipy_reference.py), not with the
package's solver, on a finer mesh (icosphere(7), N = 492) than the one the fit
uses (icosphere(5), N = 252, as tests/test_fit.py), and measured as a point
cloud sampled here (not with fitting.sample_cloud): points uniform on the
target's triangles, in random order, turned about z, shifted in x and y, with
Gaussian noise.

The two meshes describe the same continuum shell when the constants per area
are the same (docs/model.md; benchmarks/speed_accuracy.py's mesh section): the
2D Young's modulus ~ C_s / L0^2, so C_s scales with L0^2; the bending
rigidity ~ C_b is the same; the adhesion per area ~ eps N / (4 pi R^2), so
eps scales like 1/N. The fit runs at eps = 1 on icosphere(5); the target is
relaxed at C_s (L0_7 / L0_5)^2, the same C_b and eps = N_5 / N_7, and the
truth the fit should recover is (C_s, C_b).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import adhesive_shell as a
import reference as ref
import scipy_reference
from adhesive_shell.fitting import fit
from adhesive_shell.observables import classify

FIT_NU, TARGET_NU = 5, 7
NOISE = 1e-3  # sigma, on every coordinate
POINTS = 400


@pytest.fixture(scope="module")
def meshes():
    return a.icosphere(FIT_NU, 0.75), a.icosphere(TARGET_NU, 0.75)


def target_constants(C_s, fit_mesh, target_mesh):
    """(C_s, eps) on the target mesh for the continuum shell that (C_s, eps = 1)
    is on the fit mesh (module docstring); L0 from the reference's springs."""
    l_fit = ref.mean_spring_length(fit_mesh.faces, fit_mesh.rest_positions)
    l_target = ref.mean_spring_length(target_mesh.faces, target_mesh.rest_positions)
    return C_s * (l_target / l_fit) ** 2, fit_mesh.n_beads / target_mesh.n_beads


def scipy_target(C_s, C_b, fit_mesh, target_mesh, tol=1e-6):
    cs_t, eps_t = target_constants(C_s, fit_mesh, target_mesh)
    return scipy_reference.relax(target_mesh, cs_t, C_b, a.initial_positions(target_mesh, seed=0),
                                 eps=eps_t, tol=tol)


def measure(x, faces, rng, m=POINTS, noise=NOISE):
    """``m`` points uniform on the triangles of shape ``x`` (area-weighted
    triangle, uniform barycentric point), shuffled, turned by a random angle
    about z, shifted by N(0, 1) sigma in x and y, plus N(0, noise) on every
    coordinate."""
    x = np.asarray(x, dtype=np.float64)
    tri = x[np.asarray(faces)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    pick = rng.choice(len(tri), size=m, p=area / area.sum())
    u, v = rng.random(m), rng.random(m)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[pick]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    pts = pts[rng.permutation(m)]
    phi = rng.uniform(0, 2 * np.pi)
    rot = np.array([[math.cos(phi), -math.sin(phi), 0.0], [math.sin(phi), math.cos(phi), 0.0],
                    [0.0, 0.0, 1.0]])
    pts = pts @ rot.T + np.array([rng.normal(0, 1), rng.normal(0, 1), 0.0])
    return pts + rng.normal(0, noise, pts.shape)


def h_over_R(x, mesh):
    z = np.asarray(x, dtype=np.float64)[:, 2]
    z0 = np.asarray(mesh.rest_positions, dtype=np.float64)[:, 2]
    return ((z0.max() - z0.min()) - (z.max() - z.min())) / 0.75


# The classes are those of tests/test_fit.py's points on icosphere(5): a disc
# and a ring, away from the transition.
@pytest.mark.parametrize("C_s, C_b, shape_class", [(100.0, 4.0, "b"), (50.0, 2.0, "c")])
def test_fit_recovers_constants_of_a_finer_independent_shell(meshes, C_s, C_b, shape_class):
    """fit() on icosphere(5) recovers (C_s, C_b) from a point cloud of the
    SciPy-relaxed icosphere(7) shell.

    Band 10% on each constant: the fit mesh is a coarser discretisation of the
    target's continuum shell; at the same continuum constants the two meshes'
    H/R differ by less than 5% (asserted here, both relaxed with SciPy;
    measured 2.7% for the disc, 3.7% for the ring), and H/R moves at least
    half as fast as the constants (d log(H/R) / d log C_b = -0.7 and
    d log(H/R) / d log C_s = -1.3 between neighbouring disc states of the
    committed scaling study at C_s = 200, and -0.64 in C_b between its ring
    states at C_s = 100), so a constant absorbs at most twice that gap.

    Reported error: none it can vouch for. The residuals here are the
    faceting misfit between the meshes (RMS 3.3e-3 sigma, three times the
    noise) more than noise, smooth over the surface, so neighbouring
    residuals are correlated (measured 0.69 for the disc, 0.70 for the ring,
    against 0.007 for the ring measured on the fit's own mesh:
    studies/fit_independent) and error bars
    that count noise only would be too narrow. The fit must say so:
    ``model_fits`` False, neither constant identified, standard errors inf.
    """
    fit_mesh, target_mesh = meshes
    target = scipy_target(C_s, C_b, fit_mesh, target_mesh)
    assert target["converged"], target["max_grad"]
    assert classify(target["x"], target_mesh)[0] == shape_class
    same = scipy_reference.relax(fit_mesh, C_s, C_b, a.initial_positions(fit_mesh, seed=0))
    assert same["converged"] and classify(same["x"], fit_mesh)[0] == shape_class
    gap = abs(h_over_R(same["x"], fit_mesh) / h_over_R(target["x"], target_mesh) - 1)
    assert gap < 0.05, gap

    cloud = measure(target["x"], target_mesh.faces, np.random.default_rng(20240613))
    # No hop and no fallback on the default starts: both look for another
    # minimum, and cannot mend a mesh coarser than the measured shell
    # (measured: the hops, and the default starts in studies/fit_independent,
    # leave these flags as they are).
    result = fit(cloud, fit_mesh, starts=[(C_s * 1.3, C_b / 1.2)], progress=False, hops=0,
                 fallback=False)
    assert result.converged, result.message
    for name, true in (("C_s", C_s), ("C_b", C_b)):
        got = getattr(result, name)
        assert abs(got / true - 1) <= 0.10, (name, got, true)
        assert not getattr(result, f"{name}_identified"), name
        assert getattr(result, f"{name}_std") == math.inf, name
    assert not result.model_fits and result.misfit_correlation > a.fitting.MISFIT_CORRELATION
    assert "misses the data by more than their noise" in result.message, result.message


#: A stiff, thick shell: h = (8 C_b L0^2 / C_s)^(1/2) = 2.8 L0 on icosphere(5),
#: H/R = 0.003: it barely deforms.
STIFF = (1000.0, 1000.0)


def test_stiff_sphere_shape_barely_depends_on_cb(meshes):
    """The premise of the next test, with SciPy on the fit mesh: at C_s = 1000,
    dividing C_b = 1000 by 4 moves the beads by less, in RMS, than the
    measurement noise moves each point (sqrt(3) x 1e-3 sigma in 3D), and no
    bead by more than half the fit mesh's chord sag L0^2 / (8 R) (5.4e-3
    sigma: how far its flat triangles lie from a finer surface, a misfit no
    constant can remove). Measured: RMS 1.1e-3, largest 1.3e-3 sigma."""
    fit_mesh, _ = meshes
    start = a.initial_positions(fit_mesh, seed=0)
    shapes = []
    for C_b in (STIFF[1], STIFF[1] / 4):
        s = scipy_reference.relax(fit_mesh, STIFF[0], C_b, start)
        assert s["converged"], s["max_grad"]
        assert classify(s["x"], fit_mesh)[0] == "a"
        shapes.append(s["x"])
    sag = fit_mesh.mean_spring_length ** 2 / (8 * 0.75)
    moved = np.linalg.norm(shapes[1] - shapes[0], axis=1)
    assert np.sqrt(np.mean(moved ** 2)) < math.sqrt(3) * NOISE, moved
    assert moved.max() < 0.5 * sag, (moved.max(), sag)


def test_fit_flags_constants_the_data_do_not_determine(meshes):
    """Target: the stiff shell (C_s, C_b) = (1000, 1000) (on the fit mesh's
    scale) relaxed with SciPy on icosphere(7), measured like the other fits,
    fitted from the usual nearby start (1.3 C_s, C_b / 1.2) with 10
    Levenberg-Marquardt iterations. Its shape barely depends on C_b (previous
    test), so what an honest fit reports here is either that the constants
    are not determined (infinite standard errors, or the message saying so),
    or error bars that cover the truth: each true constant within 3 standard
    errors of log C (the fit's own parameters, ``cov_log``).

    Measured: C_b is reported not determined (95% profile 17.9-654, std
    inf). C_s's interval, (1841, 5150) about 2987, does not contain 1000: on
    a mesh coarser than the measured shell the faceting misfit (residual RMS
    3.3e-3 sigma, three times the noise) pulls the fit, and the profile's
    threshold counts only the noise; the fit says so (neighbouring residuals
    correlated, 0.66: model_fits False, nothing identified;
    docs/guide/fitting.md). The same target on the fit's own mesh is the
    next test."""
    fit_mesh, target_mesh = meshes
    target = scipy_target(*STIFF, fit_mesh, target_mesh)
    assert target["converged"], target["max_grad"]
    cloud = measure(target["x"], target_mesh.faces, np.random.default_rng(1))
    # No hop and no fallback, as in the test before.
    result = fit(cloud, fit_mesh, starts=[(STIFF[0] * 1.3, STIFF[1] / 1.2)], progress=False,
                 max_iterations=10, hops=0, fallback=False)
    flagged = (not (math.isfinite(result.C_s_std) and math.isfinite(result.C_b_std))
               or "not both determined" in result.message)
    covered = False
    if result.cov_log is not None:
        std_log = np.sqrt(np.diag(result.cov_log))
        off = np.abs(np.log([result.C_s / STIFF[0], result.C_b / STIFF[1]]))
        covered = bool(np.all(np.isfinite(std_log)) and np.all(off <= 3 * std_log))
    # The faceting misfit is seen in the residuals, so nothing is claimed.
    assert not result.model_fits and not (result.C_s_identified or result.C_b_identified)
    assert flagged or covered, (result.C_s, result.C_s_std, result.C_b, result.C_b_std,
                                result.message)


def _same_mesh_fit(C_s, C_b, mesh, seed):
    """A target relaxed with SciPy on the fit's own mesh (no discretisation
    misfit: only the measurement noise), measured as above, fitted from the
    usual nearby start."""
    target = scipy_reference.relax(mesh, C_s, C_b, a.initial_positions(mesh, seed=0))
    assert target["converged"], target["max_grad"]
    cloud = measure(target["x"], mesh.faces, np.random.default_rng(seed))
    return fit(cloud, mesh, starts=[(C_s * 1.3, C_b / 1.2)], progress=False)


def test_profile_of_a_stiff_sphere_contains_the_truth_and_says_it_is_not_determined(meshes):
    """The stiff shell on the fit's own mesh: each 95% profile interval
    contains the truth, and neither constant is reported identified (each
    interval reaches beyond a factor 2 of the fit, or is open), so neither
    gets a Gauss-Newton error bar. Measured: C_s 1114 in (479, 1768), C_b 991
    in (453, 2300)."""
    fit_mesh, _ = meshes
    result = _same_mesh_fit(*STIFF, fit_mesh, seed=1)
    assert result.converged, result.message
    for name, true in zip(("C_s", "C_b"), STIFF):
        lo, hi = getattr(result, f"{name}_interval")
        assert lo <= true <= hi, (name, lo, true, hi)
        assert not getattr(result, f"{name}_identified"), (name, lo, hi)
        assert getattr(result, f"{name}_std") == math.inf, name
        assert f"{name} is not determined" in result.message, result.message
    assert result.profile["delta_loss"] > 0


def test_profile_of_a_ring_is_tight_identified_and_contains_the_truth(meshes):
    """A ring (50, 2) on the fit's own mesh: both constants identified, each
    interval a few percent wide and containing the truth, and the
    Gauss-Newton error bar kept (it agrees with the profile), and the
    residuals are the noise (neighbouring ones uncorrelated). Measured:
    C_s 50.01 in (49.82, 50.20), C_b 1.9990 in (1.9948, 2.0033), neighbour
    correlation 0.007."""
    fit_mesh, _ = meshes
    result = _same_mesh_fit(50.0, 2.0, fit_mesh, seed=20240613)
    assert result.converged, result.message
    for name, true in (("C_s", 50.0), ("C_b", 2.0)):
        lo, hi = getattr(result, f"{name}_interval")
        assert lo <= true <= hi, (name, lo, true, hi)
        assert hi / lo < 1.05, (name, lo, hi)
        assert getattr(result, f"{name}_identified"), (name, lo, hi)
        assert result.model_fits and abs(result.misfit_correlation) < 0.15
        std = getattr(result, f"{name}_std")
        assert math.isfinite(std) and std > 0, name
        # The profile's half-widths and 1.96 std agree within the factor used.
        got = getattr(result, name)
        for side in (np.log(got / lo), np.log(hi / got)):
            assert 0.5 <= side / (1.96 * std / got) <= 2.0, (name, side, std)
