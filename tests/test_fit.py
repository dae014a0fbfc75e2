"""Fitting (C_s, C_b) to shapes the package relaxed at known constants:
rotated, translated, resampled to another M, with noise; and to observables."""

import json

import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell import cli
from adhesive_shell.fit import contact_radius, fit, observable_values
from adhesive_shell.implicit import equilibrium

MESH_NU = 5


@pytest.fixture(scope="module")
def mesh():
    return a.icosphere(MESH_NU, 0.75)


def _measured(x, faces, rng, m=400, noise=1e-3, move=True):
    """Points sampled uniformly on the triangles (not at the beads), rotated
    about z and shifted in x and y (unless ``move`` is False), with Gaussian
    noise."""
    tri = x[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    pick = rng.choice(len(faces), size=m, p=area / area.sum())
    u, v = rng.random(m), rng.random(m)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[pick]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    if not move:
        return pts + rng.normal(0, noise, pts.shape)
    angle = rng.uniform(0, 2 * np.pi)
    rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0],
                    [0, 0, 1]])
    pts = pts @ rot.T + np.array([rng.normal(0, 2), rng.normal(0, 2), 0.0])
    return pts + rng.normal(0, noise, pts.shape)


# Points of classes b, c, d on this coarser mesh (its L0 is larger, so the
# classes sit at other constants than on the paper's), away from transitions.
@pytest.mark.parametrize("cs, cb, expected_class", [(100.0, 4.0, "b"), (50.0, 2.0, "c"),
                                                    (150.0, 0.6, "d")])
def test_fit_recovers_constants_from_a_point_cloud(mesh, cs, cb, expected_class):
    rng = np.random.default_rng(int(cs * cb))
    x, ok = equilibrium(a.Params.create(cs, cb), mesh, tol=1e-9)
    assert bool(ok)
    assert a.classify(np.asarray(x), mesh)[0] == expected_class
    cloud = _measured(np.asarray(x), np.asarray(mesh.faces), rng)
    result = fit(cloud, mesh, starts=[(cs * 1.3, cb / 1.2)])
    assert result.converged, result.message
    for name, true in (("C_s", cs), ("C_b", cb)):
        got, std = getattr(result, name), getattr(result, f"{name}_std")
        assert np.isfinite(std) and std > 0
        assert abs(got - true) <= 3 * std, (name, got, true, std)
        assert abs(got - true) / true < 0.1, (name, got, true)
    assert result.history[0] > result.loss


def test_fit_observables_recovers_constants_within_uncertainty(mesh):
    x, ok = equilibrium(a.Params.create(100.0, 4.0), mesh, tol=1e-9)
    obs = {k: float(v) for k, v in observable_values(x, mesh).items()}
    target = {"H_over_R": (obs["H_over_R"], 1e-5), "Delta": (obs["Delta"], 1e-3 * obs["Delta"]),
              "contact_radius": (obs["contact_radius"], 1e-4)}
    result = fit(target, mesh, starts=[(130.0, 3.3)])
    assert result.converged, result.message
    for name, true in (("C_s", 100.0), ("C_b", 4.0)):
        got, std = getattr(result, name), getattr(result, f"{name}_std")
        assert np.isfinite(std) and abs(got - true) <= 3 * std, (name, got, true, std)
        assert abs(got - true) / true < 0.05, (name, got, true)


def test_one_observable_cannot_pin_two_constants(mesh):
    x, _ = equilibrium(a.Params.create(100.0, 4.0), mesh, tol=1e-9)
    target = {"H_over_R": float(observable_values(x, mesh)["H_over_R"])}
    result = fit(target, mesh, starts=[(130.0, 3.3)], max_iterations=5)
    assert not np.isfinite(result.C_s_std) and "not both determined" in result.message


def test_contact_radius_is_close_to_the_contact_analysis(mesh):
    x, _ = equilibrium(a.Params.create(100.0, 4.0), mesh, tol=1e-8)
    hard = a.contact(np.asarray(x), mesh)["radius"]
    assert abs(float(contact_radius(x)) - hard) < 0.1 * hard


@pytest.mark.parametrize("target, match", [
    (np.zeros((5, 2)), "shape"), (np.array([[0, 0, np.nan]] * 4), "non-finite"),
    ({"H_over_R": 3.0}, "range"), ({"Delta": -0.1}, "range"), ({"volume": 1.0}, "unknown"),
    ({}, "empty"), ({"H_over_R": (0.1, 0.0)}, "uncertainty")])
def test_bad_targets(mesh, target, match):
    with pytest.raises(ValueError, match=match):
        fit(target, mesh)


def test_cli_fit_json_and_errors(tmp_path, mesh):
    x, _ = equilibrium(a.Params.create(100.0, 4.0), mesh, tol=1e-9)
    path = tmp_path / "shape.npy"
    np.save(path, np.asarray(x)[::2])
    out = tmp_path / "fit.json"
    rc = cli.main(["fit", str(path), "--nu", str(MESH_NU), "--json", str(out),
                   "--max-iterations", "20"])
    record = json.loads(out.read_text())
    assert {"C_s", "C_b", "C_s_std", "C_b_std", "converged", "loss"} <= set(record)
    assert rc == (0 if record["converged"] else 1)
    bad = tmp_path / "bad.npy"
    np.save(bad, np.zeros((4, 2)))
    assert cli.main(["fit", str(bad)]) == 2
    assert cli.main(["fit", "--observables", "H_R=5"]) == 2
    assert cli.main(["fit", str(tmp_path / "missing.npy")]) == 2
