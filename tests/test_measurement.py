"""Shapes seen in part (adhesive_shell.measurement): the synthetic height map
and silhouette against the geometry of a sphere, the fit's residuals against
those measurements (zero at the measured shape, derivatives against finite
differences), and fits that recover known constants from a height map, a
side view and a confocal cloud without its contact region."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell import cli, measurement
from adhesive_shell.fitting import _HeightMap, _Silhouette, fit, sample_cloud
from adhesive_shell.implicit import equilibrium
from adhesive_shell.measurement import HeightMap, Silhouette, edges, height_map, silhouette

R = 0.75


@pytest.fixture(scope="module")
def mesh():
    return a.icosphere(5, R)


@pytest.fixture(scope="module")
def disc(mesh):
    """Class (b) at (100, 4) on icosphere(5) (tests/test_fit.py's point)."""
    x, ok = equilibrium(a.Params.create(100.0, 4.0), mesh, tol=1e-9, precondition="none")
    assert bool(ok)
    return np.asarray(x)


def lifted(mesh, z0=2.0):
    return np.asarray(mesh.rest_positions) + np.array([0.0, 0.0, z0])


def test_edges_are_each_shared_by_two_faces(mesh):
    e, f = edges(mesh.faces)
    faces = np.asarray(mesh.faces)
    assert len(e) == 3 * len(faces) // 2
    assert len({tuple(p) for p in e}) == len(e)
    for (i, j), (f1, f2) in zip(e[:50], f[:50]):
        assert f1 != f2 and {i, j} <= set(faces[f1]) and {i, j} <= set(faces[f2])


def test_height_map_of_a_sphere_is_its_upper_cap(mesh):
    x = lifted(mesh)
    m = height_map(x, mesh.faces, move=False, spacing=0.05)
    X, Y = np.meshgrid(m.x, m.y)
    rho2 = X ** 2 + Y ** 2
    inside = rho2 < (0.9 * R) ** 2
    cap = 2.0 + np.sqrt(R ** 2 - rho2[inside])
    # The faceted sphere lies inside the round one, by at most its chord sag.
    assert np.all(m.z[inside] <= cap + 1e-12)
    assert np.max(cap - m.z[inside]) < 0.03
    assert np.all(m.z[rho2 > (1.01 * R) ** 2] == 0.0)  # the substrate
    # Pixels above the floor are the shell's and only those.
    assert len(m.points) == np.count_nonzero(m.z > m.floor)


def test_silhouette_of_a_sphere_is_a_circle(mesh):
    x = lifted(mesh)
    s = silhouette(x, mesh.faces, angle=0.3, offset=0.5, levels=40)
    u, z = s.points[:, 0] - 0.5, s.points[:, 1]
    r = np.hypot(u, z - 2.0)
    assert np.all(r <= R + 1e-12) and np.all(r > R - 0.03)
    assert np.allclose(np.sort(u[0::2]), np.sort(-u[1::2]), atol=0.03)  # left and right


@pytest.mark.parametrize("kind", ["height_map", "silhouette"])
def test_residuals_vanish_on_the_measured_shape_and_have_the_right_derivative(mesh, disc, kind):
    if kind == "height_map":
        data = height_map(disc, mesh.faces, move=False, spacing=0.1)
        problem, pose = _HeightMap(data, mesh), np.zeros(3)
    else:
        data = silhouette(disc, mesh.faces, angle=0.7, offset=0.0, levels=30)
        problem, pose = _Silhouette(data, mesh), np.array([0.7, 0.0])
    corr = problem.correspond(disc, pose)
    r = np.asarray(problem.residuals(jnp.asarray(disc), jnp.asarray(pose), corr))
    assert np.max(np.abs(r)) < 1e-9
    # Derivatives at a moved shape and pose, correspondences held: JVP against
    # central differences.
    rng = np.random.default_rng(0)
    y = disc + 0.01 * rng.normal(size=disc.shape)
    q = pose + 0.01 * rng.normal(size=pose.shape)
    corr = problem.correspond(y, q)
    t_x, t_q = rng.normal(size=y.shape), rng.normal(size=q.shape)

    def f(s):
        return np.asarray(problem.residuals(jnp.asarray(y + s * t_x), jnp.asarray(q + s * t_q),
                                            corr))

    jvp = jax.jvp(lambda yy, qq: problem.residuals(yy, qq, corr), (jnp.asarray(y), jnp.asarray(q)),
                  (jnp.asarray(t_x), jnp.asarray(t_q)))[1]
    h = 1e-6
    assert np.allclose(np.asarray(jvp), (f(h) - f(-h)) / (2 * h), rtol=1e-6, atol=1e-9)


def check_recovered(result, truth=(100.0, 4.0), within=0.05):
    assert result.converged, result.message
    for name, true in zip(("C_s", "C_b"), truth):
        got, std = getattr(result, name), getattr(result, f"{name}_std")
        assert np.isfinite(std) and std > 0, (name, std)
        assert abs(got - true) <= 3 * std, (name, got, true, std)
        assert abs(got - true) / true < within, (name, got, true)


def test_fit_of_an_afm_height_map(mesh, disc):
    data = height_map(disc, mesh.faces, np.random.default_rng(3), spacing=0.08, noise=2e-3)
    result = fit(data, mesh, starts=[(130.0, 3.3)], progress=False)
    check_recovered(result)
    # The profile intervals hold the truth and both constants are determined.
    for name, true in (("C_s", 100.0), ("C_b", 4.0)):
        lo, hi = getattr(result, f"{name}_interval")
        assert lo < true < hi and hi / lo < 1.3, (name, lo, hi)
        assert getattr(result, f"{name}_identified")
    assert len(result.pose) == 3


def test_fit_of_a_side_view(mesh, disc):
    data = silhouette(disc, mesh.faces, np.random.default_rng(4), levels=60, noise=2e-3)
    result = fit(data, mesh, starts=[(130.0, 3.3)], progress=False, profile=False)
    check_recovered(result, within=0.1)
    assert len(result.pose) == 2


def test_fit_of_a_confocal_stack_without_its_contact_region(mesh, disc):
    """Points below 1.6 sigma (the contact region and the lower flank) are not
    measured; the residuals are measured-to-model, so nothing pulls the model
    towards the missing part."""
    cloud = sample_cloud(disc, mesh.faces, np.random.default_rng(5), 500, 1e-3)
    cloud = cloud[cloud[:, 2] > 1.6]
    assert cloud[:, 2].min() > 1.6 and len(cloud) > 200
    result = fit(cloud, mesh, starts=[(130.0, 3.3)], progress=False, profile=False)
    check_recovered(result)


def test_bad_partial_targets():
    g = np.linspace(-1, 1, 5)
    with pytest.raises(ValueError, match=r"shape \(len\(y\), len\(x\)\) = \(5, 5\)"):
        HeightMap(g, g, np.ones((4, 5)))
    with pytest.raises(ValueError, match="height map x must be increasing"):
        HeightMap(g[::-1], g, np.ones((5, 5)))
    with pytest.raises(ValueError, match="infinite"):
        HeightMap(g, g, np.full((5, 5), np.inf))
    with pytest.raises(ValueError, match="0 pixels above floor"):
        HeightMap(g, g, np.zeros((5, 5)))
    with pytest.raises(ValueError, match=r"\(K, 2\)"):
        Silhouette(np.ones((5, 3)))
    with pytest.raises(ValueError, match="below the substrate"):
        Silhouette(np.array([[0.0, 1.0], [1.0, -0.5], [2.0, 1.0]]))


def test_cli_fits_a_height_map_and_a_silhouette_and_rejects_bad_targets(tmp_path, mesh, disc,
                                                                         capsys):
    m = height_map(disc, mesh.faces, np.random.default_rng(6), spacing=0.1, noise=1e-3)
    np.savez(tmp_path / "afm.npz", x=m.x, y=m.y, z=m.z)
    s = silhouette(disc, mesh.faces, np.random.default_rng(7), levels=40, noise=1e-3)
    np.savetxt(tmp_path / "side.txt", s.points)
    assert cli.main(["fit", "--height-map", str(tmp_path / "afm.npz"), "--observables",
                     "H_R=0.2"]) == cli.EXIT_BAD_INPUT
    assert "not both: got --height-map and --observables" in capsys.readouterr().err
    np.savez(tmp_path / "bad.npz", x=m.x, z=m.z)
    assert cli.main(["fit", "--height-map", str(tmp_path / "bad.npz")]) == cli.EXIT_BAD_INPUT
    assert "no y" in capsys.readouterr().err
    assert cli.main(["fit", "--height-map", str(tmp_path / "afm.npz"), "--start",
                     "130"]) == cli.EXIT_BAD_INPUT
    assert "--start must be two positive numbers C_S,C_B, got '130'" in capsys.readouterr().err
    for flag, path in (("--height-map", "afm.npz"), ("--silhouette", "side.txt")):
        out = tmp_path / f"{path}.json"
        code = cli.main(["fit", flag, str(tmp_path / path), "--nu", "5", "--no-profile",
                         "--no-progress", "--json", str(out), "--start", "130,3.3"])
        record = json.loads(out.read_text())
        assert code == cli.EXIT_OK, record["message"]
        assert abs(record["C_s"] - 100.0) < 10 and abs(record["C_b"] - 4.0) < 0.6, record


def _point_triangle_distance(p, a, b, c):
    """Distance of point p to triangle abc, the plain way: the projection onto
    the plane if it falls inside, else the nearest of the three edges."""
    n = np.cross(b - a, c - a)
    n = n / np.linalg.norm(n)
    q = p - np.dot(p - a, n) * n
    areas = [np.dot(np.cross(v - u, q - u), n) for u, v in ((a, b), (b, c), (c, a))]
    if min(areas) >= 0:
        return abs(np.dot(p - a, n))
    best = np.inf
    for u, v in ((a, b), (b, c), (c, a)):
        t = np.clip(np.dot(p - u, v - u) / np.dot(v - u, v - u), 0.0, 1.0)
        best = min(best, np.linalg.norm(p - (u + t * (v - u))))
    return best


def _top_over_every_triangle(x, faces, px, py):
    """The topmost triangle over each point by a plain loop over every
    triangle in order (the first of equal heights), and its height."""
    top, height = np.full(len(px), -1), np.full(len(px), -np.inf)
    for k, (p, q) in enumerate(zip(px, py)):
        for f, (a_, b_, c_) in enumerate(x[faces]):
            d = (b_[0] - a_[0]) * (c_[1] - a_[1]) - (c_[0] - a_[0]) * (b_[1] - a_[1])
            if abs(d) <= 1e-14:
                continue
            l1 = ((p - a_[0]) * (c_[1] - a_[1]) - (q - a_[1]) * (c_[0] - a_[0])) / d
            l2 = ((q - a_[1]) * (b_[0] - a_[0]) - (p - a_[0]) * (b_[1] - a_[1])) / d
            if l1 >= 0 and l2 >= 0 and l1 + l2 <= 1:
                z = a_[2] + l1 * (b_[2] - a_[2]) + l2 * (c_[2] - a_[2])
                if z > height[k]:
                    top[k], height[k] = f, z
    return top, height


def test_top_surface_is_the_topmost_triangle_over_every_one():
    """measurement.top_surface, which tests each point against the triangles
    whose bounding boxes may hold it (a grid), against a loop over every
    triangle of a bumpy shell: points over it and beyond its outline, on its
    vertices and on the midpoints of its edges (where triangles tie: the
    lowest index)."""
    rng = np.random.default_rng(4)
    m = a.icosphere(4, 0.75)
    x = np.asarray(m.rest_positions) * (1 + 0.05 * rng.normal(size=(m.n_beads, 1)))
    faces = np.asarray(m.faces)
    lo, hi = x[:, :2].min(axis=0) - 0.5, x[:, :2].max(axis=0) + 0.5
    pts = np.concatenate([rng.uniform(lo, hi, (150, 2)), x[:20, :2],
                          0.5 * (x[faces[:20, 0], :2] + x[faces[:20, 1], :2])])
    top, height = measurement.top_surface(x, faces, pts[:, 0], pts[:, 1])
    want_top, want_height = _top_over_every_triangle(x, faces, pts[:, 0], pts[:, 1])
    assert (want_top >= 0).sum() > 50 and (want_top < 0).sum() > 20
    np.testing.assert_array_equal(top, want_top)
    np.testing.assert_allclose(height, want_height, rtol=0, atol=1e-12)


def test_nearest_triangle_and_segment_are_the_exact_nearest(monkeypatch):
    """measurement.nearest_triangle against every triangle of a bumpy shell,
    by the plain point-to-triangle distance (points near the surface, some on
    vertices); nearest_segment against every segment."""
    from adhesive_shell.measurement import nearest_segment, nearest_triangle

    rng = np.random.default_rng(3)
    m = a.icosphere(3, 0.75)
    x = np.asarray(m.rest_positions) * (1 + 0.05 * rng.normal(size=(m.n_beads, 1)))
    faces = np.asarray(m.faces)
    pts = x[rng.integers(len(x), size=120)] + rng.normal(0, 0.03, (120, 3))
    pts[:10] = x[:10]
    pts[10:20] *= 3.0  # far from the surface: looked up among every triangle,
    pts[20:30] = 0.3 * pts[20:30]  # as are points deep inside the shell
    got = nearest_triangle(x, faces, pts)
    for p, k in zip(pts, got):
        d = [_point_triangle_distance(p, *x[f]) for f in faces]
        assert _point_triangle_distance(p, *x[faces[k]]) <= min(d) + 1e-12
    # The candidates, looked up in a grid, are the nearest centres among all.
    tri = x[faces]
    centres = tri.mean(axis=1)
    d2 = ((pts[:, None, :] - centres[None]) ** 2).sum(axis=2)
    nearest = np.sort(np.argsort(d2, axis=1)[:, :8], axis=1)
    np.testing.assert_array_equal(measurement._nearest_centres(centres, tri, pts, 8), nearest)
    # In blocks of points (bounded memory), the same triangles.
    monkeypatch.setattr(measurement, "_BLOCK", 7)
    np.testing.assert_array_equal(nearest_triangle(x, faces, pts), got)
    seg, q = rng.normal(size=(30, 2, 2)), rng.normal(size=(50, 2))
    k, d2 = nearest_segment(seg, q)
    for p, kk, dd in zip(q, k, d2):
        dist = [np.linalg.norm(p - (s[0] + np.clip(np.dot(p - s[0], s[1] - s[0])
                                                   / np.dot(s[1] - s[0], s[1] - s[0]), 0, 1)
                                    * (s[1] - s[0]))) for s in seg]
        assert np.sqrt(dd) == pytest.approx(min(dist), abs=1e-12)
        assert dist[kk] == pytest.approx(min(dist), abs=1e-12)
