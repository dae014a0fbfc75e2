"""Scenes beyond the paper (docs/guide/scenes.md): the optional terms (floor, plate, point
force, pressure, self-avoidance) against an independent NumPy evaluation and
central finite differences; a term not in a scene is not traced; scene
validation and feasibility; neighbour lists and their rebuilds; the
self-intersection check; the compression continuation and its CLI."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import adhesive_shell as a
import reference as ref
from adhesive_shell import (PAPER_SCENE, Adhesion, Bending, Floor, Params, Plate, PointForce,
                            Pressure, Scene, SelfAvoidance, Stretching)
from adhesive_shell.selfcontact import close_pairs, neighbour_list, self_intersections

pytestmark = pytest.mark.usefixtures("strict_promotion")

C_S, C_B = 300.0, 5.0


@pytest.fixture(scope="module")
def shell():
    return a.icosphere(3, 0.75)


def squashed(mesh, seed, flatten=0.3, z_min=0.05, noise=0.01):
    """A flattened, noisy sphere: many beads near its top and bottom."""
    r = np.random.default_rng(seed)
    x = np.asarray(mesh.rest_positions) + r.normal(scale=noise, size=(mesh.n_beads, 3))
    x[:, 2] *= flatten
    x[:, 2] += z_min - x[:, 2].min()
    return x


def params_for(term, x, mesh):
    """Params with the extras ``term`` reads, chosen so the term is active at ``x``."""
    extra = {}
    if isinstance(term, Plate):
        extra["plate_height"] = float(x[:, 2].max() + 0.05)
    if isinstance(term, PointForce):
        extra["point_force"] = 2.5
    if isinstance(term, Pressure):
        extra["pressure"] = 1.7
    p = Params.create(C_S, C_B, eps=1.3, sigma=1.1, **extra)
    if isinstance(term, SelfAvoidance):
        pairs, _ = term.build(x, mesh)
        p = p.with_extra(sa_pairs=jnp.asarray(pairs), sa_reference=jnp.asarray(x))
    return p


def reference_energy(term, x, mesh, p):
    faces = np.asarray(mesh.faces)
    if isinstance(term, Floor):
        return ref.wall_energy(x[:, 2], term.eps, term.sigma)
    if isinstance(term, Plate):
        return ref.wall_energy(float(p.extra["plate_height"]) - x[:, 2], term.eps, term.sigma)
    if isinstance(term, PointForce):
        d = np.asarray(term.direction)
        return -float(p.extra["point_force"]) * sum(float(x[b] @ d) for b in term.beads)
    if isinstance(term, Pressure):
        return -float(p.extra["pressure"]) * ref.enclosed_volume(x, faces)
    if isinstance(term, SelfAvoidance):
        return ref.self_avoidance_energy(x, faces, mesh.rest_positions, C_S, term.cutoff,
                                         term.strength)
    raise KeyError(term)


NEW_TERMS = [Floor(), Floor(eps=2.0, sigma=0.2), Plate(), Plate(eps=0.5, sigma=0.15),
             PointForce(beads=(0, 5, 17), direction=(0.3, -0.2, -1.0)), Pressure(),
             SelfAvoidance(), SelfAvoidance(cutoff=1.2, strength=2.0)]


@pytest.mark.parametrize("term", NEW_TERMS, ids=repr)
def test_energy_matches_numpy_reference(term, shell):
    for seed in (0, 1):
        x = squashed(shell, seed, flatten=0.05 if isinstance(term, SelfAvoidance) else 0.3)
        p = params_for(term, x, shell)
        want = reference_energy(term, x, shell, p)
        got = float(jax.jit(lambda x, p: term.energy(x, p, shell))(jnp.asarray(x), p))
        assert want != 0.0, "the configuration must make the term active"
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("term", NEW_TERMS, ids=repr)
def test_gradient_matches_central_differences(term, shell, rng):
    x = squashed(shell, 2, flatten=0.05 if isinstance(term, SelfAvoidance) else 0.3)
    p = params_for(term, x, shell)
    scene = Scene((term,))
    energy = jax.jit(lambda x: scene.energy(x, p, shell))
    _, g = jax.jit(lambda x: scene.value_and_grad(x, p, shell))(jnp.asarray(x))
    h = 1e-6
    for _ in range(3):
        v = rng.standard_normal(x.shape)
        v /= np.linalg.norm(v)
        fd = (float(energy(jnp.asarray(x + h * v))) - float(energy(jnp.asarray(x - h * v)))) / (2 * h)
        an = float(np.sum(np.asarray(g) * v))
        assert abs(fd - an) <= 1e-6 * max(1.0, abs(an)), (fd, an)


def test_plate_force_is_minus_energy_derivative_in_height(shell):
    x = squashed(shell, 3)
    plate = Plate()
    p = params_for(plate, x, shell)
    h0 = float(p.extra["plate_height"])

    def e(h):
        return float(plate.energy(jnp.asarray(x), p.with_extra(plate_height=jnp.asarray(h)), shell))

    d = 1e-7
    fd = -(e(h0 + d) - e(h0 - d)) / (2 * d)
    force = float(plate.force(jnp.asarray(x), p))
    assert force > 0
    np.testing.assert_allclose(force, fd, rtol=1e-6)


def test_pressure_energy_derivative_is_minus_volume(shell):
    x = squashed(shell, 4)
    p = params_for(Pressure(), x, shell)
    dE_dP = jax.grad(lambda q: Pressure().energy(jnp.asarray(x), p.with_extra(pressure=q), shell))(
        jnp.asarray(1.7))
    np.testing.assert_allclose(float(dE_dP), -ref.enclosed_volume(x, shell.faces), rtol=1e-12)


def _eqn_count(jaxpr) -> int:
    """Equations of a jaxpr, counted into sub-jaxprs (while, cond, scan bodies)."""
    n = 0
    for eqn in jaxpr.eqns:
        n += 1
        for v in eqn.params.values():
            for sub in (v if isinstance(v, (tuple, list)) else (v,)):
                inner = getattr(sub, "jaxpr", None)
                if inner is not None:
                    n += _eqn_count(getattr(inner, "jaxpr", inner))
    return n


def test_absent_terms_are_not_traced(shell):
    """The paper scene's relaxation contains no trace of a term it does not list:
    a marker term (cbrt, a primitive no built-in term uses) shows up in the
    relaxation's jaxpr when listed and not otherwise; and the new terms each add
    equations to the energy+gradient when listed (so they are not already there
    with zero weight)."""
    import dataclasses

    from adhesive_shell.optim import SolverConfig
    from adhesive_shell.solve import relax_one

    @dataclasses.dataclass(frozen=True)
    class Marker:
        name: str = "E_marker"

        def energy(self, x, params, mesh):
            return jnp.sum(jnp.cbrt(x[:, 2] + 10.0))

    config = SolverConfig(solver="lbfgs", tol=1e-6, max_iterations=10)
    x0 = jnp.asarray(a.initial_positions(shell))
    p = Params.create(C_S, C_B).astype(jnp.float64)

    def relax_jaxpr(scene):
        return jax.make_jaxpr(lambda p, x: relax_one(p, x, shell, scene, config).E_tot)(p, x0)

    with_marker = Scene(PAPER_SCENE.terms + (Marker(),))
    assert "cbrt" in str(relax_jaxpr(with_marker))
    paper = str(relax_jaxpr(PAPER_SCENE))
    assert "cbrt" not in paper
    # The real terms leave their own marks: a wall's unusual range is a literal
    # of the traced computation when, and only when, the wall is in the scene
    # (the other new terms read Params.extra, which the paper's params lack).
    odd = 0.123457
    assert str(odd) in str(relax_jaxpr(Scene(PAPER_SCENE.terms + (Floor(sigma=odd),))))
    assert str(odd) not in paper

    x = squashed(shell, 0)

    def vag_count(scene, p):
        return _eqn_count(jax.make_jaxpr(lambda x: scene.value_and_grad(x, p, shell))(
            jnp.asarray(x)).jaxpr)

    base = vag_count(PAPER_SCENE, Params.create(C_S, C_B))
    assert base == vag_count(Scene((Stretching(), Bending(), Adhesion())), Params.create(C_S, C_B))
    for term in (Floor(), Plate(), PointForce(), Pressure(), SelfAvoidance()):
        p_t = params_for(term, x, shell)
        assert vag_count(Scene(PAPER_SCENE.terms + (term,)), p_t) > base, term


def test_scene_validation_and_feasibility(shell):
    x = squashed(shell, 0)
    plate_scene = Scene((Stretching(), Bending(), Floor(), Plate()))
    assert plate_scene.needs_positive_z and not Scene((Stretching(), Plate())).needs_positive_z
    assert not Scene((Stretching(), Pressure(), SelfAvoidance(), PointForce())).needs_positive_z
    assert Scene((Stretching(), Floor())).needs_positive_z and PAPER_SCENE.needs_positive_z
    with pytest.raises(ValueError, match="plate_height"):
        a.relax(Params.create(C_S, C_B), shell, scene=plate_scene, x0=x)
    with pytest.raises(ValueError, match="plate_hieght"):
        a.relax(Params.create(C_S, C_B, plate_hieght=1.0), shell, scene=plate_scene, x0=x)
    with pytest.raises(ValueError, match="plate_height=nan"):
        Params.create(C_S, C_B, plate_height=float("nan"))
    with pytest.raises(ValueError, match="above the plate"):
        a.relax(Params.create(C_S, C_B, plate_height=float(x[:, 2].max())), shell,
                scene=plate_scene, x0=x)
    with pytest.raises(ValueError, match="at or below the substrate"):
        a.relax(Params.create(C_S, C_B, plate_height=5.0), shell, scene=plate_scene, x0=x - 1)
    with pytest.raises(ValueError, match="beads"):
        PointForce(beads=(-1,))
    from adhesive_shell.sweep import phase_diagram
    with pytest.raises(ValueError, match="plate_height"):
        phase_diagram([100.0], [5.0], scene=plate_scene, mesh=shell)
    p = Params.create(C_S, C_B, plate_height=float(x[:, 2].max() + 0.01))
    assert bool(plate_scene.feasible(jnp.asarray(x), p, shell))
    above = x.copy()
    above[0, 2] = float(p.extra["plate_height"]) + 1e-9
    assert not bool(plate_scene.feasible(jnp.asarray(above), p, shell))
    # A plate scene without a floor accepts beads below z = 0.
    below = x - 1.0
    assert bool(Scene((Stretching(), Plate())).feasible(jnp.asarray(below), p, shell))


PRESSURE_SCENE = Scene((Stretching(), Bending(), Adhesion(), Pressure()))
PRESSURES = [0.0, 1000.0]


@pytest.fixture(scope="module")
def pressure_batch(shell):
    """One vmapped relaxation of a batch of pressures (shared by two tests)."""
    return a.relax(Params.create(C_S, C_B, pressure=PRESSURES), shell, scene=PRESSURE_SCENE)


def test_batched_extras_relax(shell, pressure_batch):
    """A batch of pressures is one vmapped call: at P = 0 it is the paper's
    scene (the same minimum), and a positive pressure inflates the shell."""
    from adhesive_shell.energy import enclosed_volume

    batch = pressure_batch
    assert np.all(np.asarray(batch.converged))
    paper = a.relax(Params.create(C_S, C_B), shell)
    np.testing.assert_allclose(float(batch.E_tot[0]), float(paper.E_tot), rtol=1e-9)
    assert float(batch.energies["E_pressure"][0]) == 0.0
    volume = [float(enclosed_volume(batch.positions[i], shell.faces)) for i in range(2)]
    assert volume[1] > volume[0]


def test_close_pairs_and_neighbour_list_match_brute_force(shell, rng):
    pts = rng.random((400, 3))
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    iu = np.triu_indices(len(pts), 1)
    want = np.stack(iu, axis=1)[d[iu] < 0.12]
    np.testing.assert_array_equal(close_pairs(pts, 0.12), want)
    x = squashed(shell, 0, flatten=0.05)
    cut = 1.3 * shell.mean_spring_length
    got = {tuple(p) for p in neighbour_list(x, shell, cut).tolist()}
    bonded = set(map(tuple, ref.springs(shell.faces).tolist()))
    dx = np.linalg.norm(x[:, None] - x[None], axis=2)
    brute = {(i, j) for i, j in zip(*np.triu_indices(len(x), 1))
             if dx[i, j] < cut and (i, j) not in bonded}
    assert got == brute and len(got) > 0


def test_self_avoidance_rebuilds_until_converged(shell, pressure_batch):
    """Batched, with one list per member: the strong pressure inflates the shell
    by more than two half-skins, so the relaxation needs rebuilt lists, and both
    members converge to the states of the same scene without self-avoidance
    (an inflated or undeformed shell has no close pairs)."""
    scene = Scene(PRESSURE_SCENE.terms + (SelfAvoidance(),))
    avoid = a.relax(Params.create(C_S, C_B, pressure=PRESSURES), shell, scene=scene)
    assert np.all(np.asarray(avoid.converged))
    start = a.initial_positions(shell)
    moved = np.abs(np.asarray(avoid.positions[1]) - start).max()
    # Twice the half-skin a round may move: at least one rebuild was needed.
    assert moved > SelfAvoidance().skin * shell.mean_spring_length
    np.testing.assert_allclose(np.asarray(avoid.E_tot), np.asarray(pressure_batch.E_tot),
                               rtol=1e-10)
    np.testing.assert_array_equal(np.asarray(avoid.energies["E_sa"]), 0.0)


def test_self_intersection_check(shell):
    mesh = a.icosphere(5, 0.75)
    x = np.asarray(mesh.rest_positions).copy()
    assert len(self_intersections(x, mesh.faces)) == 0
    # Push the upper cap straight down through the lower one.
    cap = x[:, 2] > 0.4
    pushed = x.copy()
    pushed[cap, 2] -= 1.3
    crossing = self_intersections(pushed, mesh.faces)
    assert len(crossing) > 0
    f = np.asarray(mesh.faces)
    assert not np.any((f[crossing[:, 0]][:, :, None] == f[crossing[:, 1]][:, None, :]).any(axis=(1, 2)))
    # Two triangles through each other, and the same pair moved apart.
    tri = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.2, -0.5], [0.3, 0.2, 0.5],
                    [0.2, 0.3, 0.5]], dtype=float)
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    assert len(self_intersections(tri, faces)) == 1
    apart = tri.copy()
    apart[3:, 2] += 1.0
    assert len(self_intersections(apart, faces)) == 0
    # observe() reports it.
    r = a.relax(Params.create(C_S, C_B), shell)
    obs = a.observe(r, shell)
    assert obs["self_intersections"] == 0 and obs["self_intersecting"] is False


def test_compression_curve(tmp_path):
    from adhesive_shell import cli
    from adhesive_shell.compress import compress, reissner_stiffness

    mesh = a.icosphere(4, 0.75)
    c = compress(1000.0, 100.0, mesh, steps=4, max_indentation=0.15)
    assert c.converged.all()
    assert np.all(np.diff(c.force) > 0) and c.force[0] > 0
    assert np.all(np.diff(c.indentation) > 0)
    # The shell loses less height than the plate travels (the walls are soft).
    assert np.all(c.indentation < c.travel)
    assert c.linear_stiffness["k_reissner"] == pytest.approx(
        reissner_stiffness(1000.0, 100.0, mesh.mean_spring_length, 0.75))
    out = tmp_path / "cmp"
    rc = cli.main(["compress", "--cs", "1000", "--cb", "100", "--nu", "4", "--steps", "4",
                   "--max-indentation", "0.15", "--out", str(out)])
    assert rc == 0
    table = np.loadtxt(out / "curve.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(table[:, 3], c.force, rtol=1e-9)
    summary = json.loads((out / "compress.json").read_text())
    assert summary["linear_stiffness"]["k_reissner"] == pytest.approx(
        c.linear_stiffness["k_reissner"])
    assert (out / "compress.png").stat().st_size > 0
    assert cli.main(["compress", "--cs", "1000", "--cb", "100", "--max-indentation", "3",
                     "--out", str(out)]) == 2
