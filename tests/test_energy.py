"""Energies (docs/model.md, eqs. 1-3): values against an independent NumPy reference,
hand-written gradients against autodiff and finite differences, symmetries, the
adhesion well, degenerate and near-substrate configurations, parameter
validation, batching, and scenes that leave terms out."""

from __future__ import annotations

import functools
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import minimize_scalar

import adhesive_shell as a
import reference as ref
from adhesive_shell import Adhesion, Bending, Params, Scene, Stretching

pytestmark = pytest.mark.usefixtures("strict_promotion")

# Non-default eps and sigma, so that a missing or misplaced factor shows up.
CONSTANTS = dict(C_s=300.0, C_b=5.0, eps=1.3, sigma=1.1)
TERMS = {"E_s": Stretching(), "E_b": Bending(), "W": Adhesion()}
CASES = [("mesh", 0), ("mesh", 1), ("mesh", 2), ("small_mesh", 0), ("small_mesh", 1)]


def params(**overrides) -> Params:
    return Params.create(**{**CONSTANTS, **overrides})


def random_config(mesh, seed, noise=0.02, z_min=1.0) -> np.ndarray:
    """Undeformed sphere + Gaussian noise, shifted so that its lowest bead is at z_min."""
    r = np.random.default_rng(seed)
    x = np.asarray(mesh.rest_positions) + r.normal(scale=noise, size=(mesh.n_beads, 3))
    x[:, 2] += z_min - x[:, 2].min()
    return x


@functools.lru_cache(maxsize=None)
def compiled(term, mesh, kind):
    """Jitted energy / value_and_grad / autodiff grad of ``term`` on ``mesh``."""
    if kind == "energy":
        return jax.jit(lambda x, p: term.energy(x, p, mesh))
    if kind == "vag":
        return jax.jit(lambda x, p: term.value_and_grad(x, p, mesh))
    if kind == "grad":
        return jax.jit(jax.grad(lambda x, p: term.energy(x, p, mesh)))
    raise KeyError(kind)


_REFERENCE: dict = {}


def ref_energies(mesh, seed):
    """NumPy reference energies of ``random_config(mesh, seed)`` (cached)."""
    key = (mesh.digest, seed)
    if key not in _REFERENCE:
        _REFERENCE[key] = ref.energies(random_config(mesh, seed), mesh, **CONSTANTS)
    return _REFERENCE[key]


def _grad_scale(g) -> float:
    return float(np.max(np.abs(np.asarray(g))))


# --------------------------------------------------------------- values vs NumPy


@pytest.mark.parametrize("mesh_name, seed", CASES)
@pytest.mark.parametrize("name", list(TERMS))
def test_energy_matches_numpy_reference(request, mesh_name, seed, name):
    mesh = request.getfixturevalue(mesh_name)
    term, p = TERMS[name], params()
    x = jnp.asarray(random_config(mesh, seed))
    expected = ref_energies(mesh, seed)[name]
    assert term.name == name
    assert abs(expected) > 1.0  # a real test: the energy is far from zero
    # Unjitted and jitted, energy and value_and_grad.
    assert float(term.energy(x, p, mesh)) == pytest.approx(expected, rel=1e-12, abs=0)
    assert float(compiled(term, mesh, "energy")(x, p)) == pytest.approx(expected, rel=1e-12, abs=0)
    value, grad = compiled(term, mesh, "vag")(x, p)
    assert float(value) == pytest.approx(expected, rel=1e-12, abs=0)
    assert grad.shape == x.shape and grad.dtype == jnp.float64


@pytest.mark.parametrize("mesh_name, seed", [("mesh", 0), ("small_mesh", 1)])
def test_paper_scene_matches_numpy_reference(request, mesh_name, seed):
    mesh = request.getfixturevalue(mesh_name)
    p = params()
    x = jnp.asarray(random_config(mesh, seed))
    expected = ref_energies(mesh, seed)
    components = jax.jit(lambda x, p: a.PAPER_SCENE.components(x, p, mesh))(x, p)
    assert set(components) == {"E_s", "E_b", "W"}
    for k, v in components.items():
        assert float(v) == pytest.approx(expected[k], rel=1e-12, abs=0)
    total = sum(expected.values())
    scale = sum(abs(v) for v in expected.values())
    assert abs(float(compiled(a.PAPER_SCENE, mesh, "energy")(x, p)) - total) <= 1e-12 * scale
    value, grad = compiled(a.PAPER_SCENE, mesh, "vag")(x, p)
    assert abs(float(value) - total) <= 1e-12 * scale
    autodiff = compiled(a.PAPER_SCENE, mesh, "grad")(x, p)
    assert float(jnp.max(jnp.abs(grad - autodiff))) <= 1e-10 * _grad_scale(autodiff)


@pytest.mark.parametrize("mesh_name", ["mesh", "small_mesh"])
def test_undeformed_sphere_stores_no_stretching_energy(request, mesh_name):
    mesh = request.getfixturevalue(mesh_name)
    p = params()
    x0 = np.asarray(mesh.rest_positions)
    for x in (x0, x0 + np.array([0.0, 0.0, 1.75]), x0 + np.array([0.3, -0.2, 2.0])):
        x = jnp.asarray(x)
        assert abs(float(Stretching().energy(x, p, mesh))) <= 1e-20
        value, grad = Stretching().value_and_grad(x, p, mesh)
        assert abs(float(value)) <= 1e-20
        assert _grad_scale(grad) <= 1e-9
    # Bending does not vanish on the sphere (no spontaneous curvature) and matches the reference.
    x = jnp.asarray(x0 + np.array([0.0, 0.0, 1.75]))
    expected = ref.bending_energy(np.asarray(x), CONSTANTS["C_b"], mesh.faces)
    assert expected > 1.0
    assert float(Bending().energy(x, p, mesh)) == pytest.approx(expected, rel=1e-12, abs=0)


# -------------------------------------------------------------------- gradients


@pytest.mark.parametrize("mesh_name, seed", CASES)
@pytest.mark.parametrize("name", list(TERMS))
def test_hand_gradient_matches_autodiff(request, mesh_name, seed, name):
    mesh = request.getfixturevalue(mesh_name)
    term, p = TERMS[name], params()
    x = jnp.asarray(random_config(mesh, seed))
    _, grad = compiled(term, mesh, "vag")(x, p)
    autodiff = compiled(term, mesh, "grad")(x, p)
    scale = _grad_scale(autodiff)
    assert scale > 1.0
    assert float(jnp.max(jnp.abs(grad - autodiff))) <= 1e-10 * scale


@pytest.mark.parametrize("mesh_name, seed", [("mesh", 0), ("mesh", 3), ("small_mesh", 2)])
@pytest.mark.parametrize("name", list(TERMS))
def test_gradients_match_central_finite_differences(request, mesh_name, seed, name):
    mesh = request.getfixturevalue(mesh_name)
    term, p = TERMS[name], params()
    x = random_config(mesh, seed)
    energy = compiled(term, mesh, "energy")
    _, hand = compiled(term, mesh, "vag")(jnp.asarray(x), p)
    autodiff = compiled(term, mesh, "grad")(jnp.asarray(x), p)
    hand, autodiff = np.asarray(hand).reshape(-1), np.asarray(autodiff).reshape(-1)
    scale = float(np.max(np.abs(hand)))
    h = 1e-6

    def e(y):
        return float(energy(jnp.asarray(y.reshape(x.shape)), p))

    flat = x.reshape(-1)
    r = np.random.default_rng(100 + seed)
    # Random coordinates, plus the largest-gradient one for W (only z matters there).
    coords = r.choice(flat.size, size=30, replace=False)
    coords = np.unique(np.append(coords, np.argmax(np.abs(hand))))
    fd = np.empty(len(coords))
    for k, i in enumerate(coords):
        up, down = flat.copy(), flat.copy()
        up[i] += h
        down[i] -= h
        fd[k] = (e(up) - e(down)) / (2 * h)
    for g in (hand, autodiff):
        assert np.max(np.abs(fd - g[coords])) <= 1e-6 * scale

    # Directional derivative along a random unit direction.
    v = r.normal(size=flat.size)
    v /= np.linalg.norm(v)
    fd_dir = (e(flat + h * v) - e(flat - h * v)) / (2 * h)
    norm = float(np.linalg.norm(hand))
    for g in (hand, autodiff):
        assert abs(fd_dir - float(g @ v)) <= 1e-6 * norm
    assert abs(float(hand @ v)) > 1e-3 * norm  # the direction really probes the gradient


# ------------------------------------------------------------------- symmetries


def _rotation(axis, angle):
    c, s = math.cos(angle), math.sin(angle)
    if axis == "z":
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    if axis == "x":
        return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])
    raise KeyError(axis)


@pytest.mark.parametrize("mesh_name, seed", [("mesh", 0), ("small_mesh", 1)])
def test_total_energy_symmetries(request, mesh_name, seed):
    mesh = request.getfixturevalue(mesh_name)
    p = params()
    x = random_config(mesh, seed)
    energy = compiled(a.PAPER_SCENE, mesh, "energy")
    vag = compiled(a.PAPER_SCENE, mesh, "vag")
    e0 = float(energy(jnp.asarray(x), p))
    _, g0 = vag(jnp.asarray(x), p)
    g0 = np.asarray(g0)
    scale = _grad_scale(g0)

    shifted = x + np.array([0.37, -1.21, 0.0])
    rz = _rotation("z", 2.345)
    centre = np.array([0.4, -0.7, 0.0])  # rotation about an arbitrary vertical axis
    rotated = (x - centre) @ rz.T + centre
    for y in (shifted, rotated):
        assert float(energy(jnp.asarray(y), p)) == pytest.approx(e0, rel=1e-12, abs=0)
        assert float(vag(jnp.asarray(y), p)[0]) == pytest.approx(e0, rel=1e-12, abs=0)
    # The gradient turns with the shell.
    g_rot = np.asarray(vag(jnp.asarray(rotated), p)[1])
    assert np.max(np.abs(g_rot - g0 @ rz.T)) <= 1e-10 * scale
    # The three zero modes carry no gradient, while the vertical force does not vanish.
    assert abs(g0[:, 0].sum()) <= 1e-10 * scale * mesh.n_beads
    assert abs(g0[:, 1].sum()) <= 1e-10 * scale * mesh.n_beads
    torque_z = np.sum(x[:, 0] * g0[:, 1] - x[:, 1] * g0[:, 0])
    assert abs(torque_z) <= 1e-10 * scale * mesh.n_beads
    assert abs(g0[:, 2].sum()) > 1e-3 * scale

    # Tilting the shell (rotation about x through its centre) changes W and so E_tot,
    # but not the intrinsic elastic energies.
    c = x.mean(axis=0)
    tilted = (x - c) @ _rotation("x", 0.3).T + c
    assert tilted[:, 2].min() > 0.5
    assert abs(float(energy(jnp.asarray(tilted), p)) - e0) > 1e-6 * abs(e0)
    components = jax.jit(lambda x, p: a.PAPER_SCENE.components(x, p, mesh))
    before = components(jnp.asarray(x), p)
    after = components(jnp.asarray(tilted), p)
    for k in ("E_s", "E_b"):
        assert float(after[k]) == pytest.approx(float(before[k]), rel=1e-12, abs=0)
    assert abs(float(after["W"]) - float(before["W"])) > 1e-6 * abs(float(before["W"]))


# --------------------------------------------------------------- adhesion well


def test_well_constants():
    assert a.energy.WELL_HEIGHT == pytest.approx(2.0 ** (2.0 / 9.0), rel=1e-15)
    assert a.energy.ADHESION_PREFACTOR == pytest.approx(2.0 ** (8.0 / 3.0) / 3.0, rel=1e-15)


@pytest.mark.parametrize("sigma", [1.0, 1.3])
@pytest.mark.parametrize("eps", [1.0, 2.5])
def test_adhesion_well_minimum_and_depth(eps, sigma):
    z_star = 2.0 ** (2.0 / 9.0) * sigma
    phi = jax.jit(lambda z: a.energy.adhesion_potential(z, jnp.float64(eps), jnp.float64(sigma)))
    # Fine scan.
    z = np.linspace(0.8 * sigma, 3.0 * sigma, 220_001)
    values = np.asarray(phi(jnp.asarray(z)))
    k = int(np.argmin(values))
    assert abs(z[k] - z_star) <= (z[1] - z[0])
    assert values[k] == pytest.approx(-eps, rel=1e-9)
    assert np.all(values >= -eps * (1 + 1e-14))
    # Bounded minimisation.
    res = minimize_scalar(lambda t: float(phi(jnp.float64(t))), bounds=(0.9 * sigma, 2 * sigma),
                          method="bounded", options=dict(xatol=1e-12))
    assert res.x == pytest.approx(z_star, rel=1e-6)
    assert res.fun == pytest.approx(-eps, rel=1e-13)
    # Exactly at the documented height: depth eps, zero slope, positive curvature.
    assert float(phi(jnp.float64(a.energy.WELL_HEIGHT * sigma))) == pytest.approx(-eps, rel=1e-14)
    slope = jax.grad(phi)(jnp.float64(a.energy.WELL_HEIGHT * sigma))
    assert abs(float(slope)) <= 1e-12 * eps / sigma
    assert float(jax.grad(jax.grad(phi))(jnp.float64(z_star))) > 0
    # The package's potential is eq. (3) itself.
    np.testing.assert_allclose(
        values[::1000],
        ref.ADHESION_PREFACTOR * eps * ((sigma / z[::1000]) ** 12 - (sigma / z[::1000]) ** 3),
        rtol=1e-13, atol=1e-15 * eps)


def test_adhesion_term_on_beads_in_the_well(small_mesh):
    p = params(eps=2.5, sigma=1.3)
    x = np.asarray(small_mesh.rest_positions).copy()
    x[:, 2] = a.energy.WELL_HEIGHT * 1.3
    value, grad = Adhesion().value_and_grad(jnp.asarray(x), p, small_mesh)
    assert float(value) == pytest.approx(-2.5 * small_mesh.n_beads, rel=1e-13)
    assert _grad_scale(grad) <= 1e-11


# -------------------------------------------------- degenerate and extreme input


def _exactly_degenerate(mesh, kind):
    """A configuration with a zero-area triangle (face 0), exactly (dyadic coordinates)."""
    x = random_config(mesh, 7)
    i, j, k = (int(v) for v in np.asarray(mesh.faces)[0])
    for b in (i, j):
        x[b] = np.round(x[b] * 1024) / 1024  # exact binary fractions
    if kind == "collapse":
        x[j] = x[i]  # zero-length spring i-j, two zero-area triangles
    elif kind == "midpoint":
        x[k] = (x[i] + x[j]) / 2  # k on the opposite edge: collinear, exactly
    else:
        raise KeyError(kind)
    u, v = x[j] - x[i], x[k] - x[i]
    assert np.all(np.cross(u, v) == 0)
    return x


@pytest.mark.parametrize("mesh_name", ["mesh", "small_mesh"])
@pytest.mark.parametrize("kind", ["collapse", "midpoint"])
def test_gradients_finite_with_degenerate_triangle(request, mesh_name, kind):
    mesh = request.getfixturevalue(mesh_name)
    p = params()
    x = jnp.asarray(_exactly_degenerate(mesh, kind))
    for term in (*TERMS.values(), a.PAPER_SCENE):
        value, grad = compiled(term, mesh, "vag")(x, p)
        autodiff = compiled(term, mesh, "grad")(x, p)
        energy = compiled(term, mesh, "energy")(x, p)
        assert np.isfinite(float(value)) and np.isfinite(float(energy))
        assert bool(jnp.all(jnp.isfinite(grad))), term
        assert bool(jnp.all(jnp.isfinite(autodiff))), term
        assert float(value) == pytest.approx(float(energy), rel=1e-12)
    # Stretching is smooth away from zero length: with a merely collinear triangle
    # its value and gradient still match the reference and autodiff.
    if kind == "midpoint":
        s = Stretching()
        expected = ref.stretching_energy(np.asarray(x), CONSTANTS["C_s"], mesh.faces,
                                         mesh.rest_positions)
        value, grad = compiled(s, mesh, "vag")(x, p)
        assert float(value) == pytest.approx(expected, rel=1e-12)
        autodiff = compiled(s, mesh, "grad")(x, p)
        assert float(jnp.max(jnp.abs(grad - autodiff))) <= 1e-10 * _grad_scale(autodiff)


@pytest.mark.parametrize("mesh_name", ["mesh", "small_mesh"])
def test_beads_close_to_substrate(request, mesh_name):
    mesh = request.getfixturevalue(mesh_name)
    p = params(sigma=1.0)
    x = random_config(mesh, 4, z_min=0.3)  # the whole shell low: many beads well inside sigma
    low = int(np.argmin(x[:, 2]))
    assert x[low, 2] == pytest.approx(0.3, abs=1e-15)
    xj = jnp.asarray(x)
    value, grad = compiled(Adhesion(), mesh, "vag")(xj, p)
    expected = ref.adhesion_energy(x, CONSTANTS["eps"], 1.0)
    assert expected > 1e5  # strongly repulsive
    assert float(value) == pytest.approx(expected, rel=1e-12)
    assert bool(jnp.all(jnp.isfinite(grad)))
    autodiff = compiled(Adhesion(), mesh, "grad")(xj, p)
    assert float(jnp.max(jnp.abs(grad - autodiff))) <= 1e-10 * _grad_scale(autodiff)
    # dW/dz of the lowest bead, from eq. (3) by hand.
    z = x[low, 2]
    dz = ref.ADHESION_PREFACTOR * CONSTANTS["eps"] * (-12 * z ** -13 + 3 * z ** -4)
    assert float(grad[low, 2]) == pytest.approx(dz, rel=1e-12)
    assert float(grad[low, 0]) == 0.0 and float(grad[low, 1]) == 0.0
    total_value, total_grad = compiled(a.PAPER_SCENE, mesh, "vag")(xj, p)
    assert np.isfinite(float(total_value)) and bool(jnp.all(jnp.isfinite(total_grad)))


# ------------------------------------------------------------------ parameters

_NUMBER = re.compile(r"[-+]?(?:nan|inf|\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+)", re.IGNORECASE)


@pytest.mark.parametrize("kwargs, name, value", [
    (dict(C_s=-1.0), "C_s", -1.0),
    (dict(C_b=0.0), "C_b", 0.0),
    (dict(C_b=float("nan")), "C_b", float("nan")),
    (dict(eps=-1.0), "eps", -1.0),
    (dict(sigma=float("inf")), "sigma", float("inf")),
    (dict(C_s="abc"), "C_s", "abc"),
])
def test_params_create_rejects_bad_values(kwargs, name, value):
    with pytest.raises(ValueError) as info:
        Params.create(**{**dict(C_s=100.0, C_b=1.0), **kwargs})
    message = str(info.value)
    assert name in message
    tail = message[message.index(name):]
    if isinstance(value, str):
        assert value in tail, message
    else:
        # Ignore the rule ("> 0", ">= 0"): the value itself must be stated.
        rule_free = re.sub(r"(>=|<=|>|<)\s*[-+]?\d+(\.\d*)?", "", tail)
        found = [float(t) for t in _NUMBER.findall(rule_free)]
        assert any(t == value or (math.isnan(t) and math.isnan(value)) for t in found), message


def test_params_create_accepts_valid_values():
    p = Params.create(C_s=100, C_b=2, eps=0.0, sigma=1.3)
    assert float(p.C_s) == 100.0 and float(p.C_b) == 2.0
    assert float(p.eps) == 0.0 and float(p.sigma) == 1.3
    assert np.asarray(p.C_s).dtype == np.float64


# ------------------------------------------------------------------- batching


@pytest.mark.parametrize("batch", [
    dict(C_s=[100.0, 200.0, 300.0], C_b=[1.0, 2.0, 3.0]),
    dict(C_s=150.0, C_b=[1.0, 2.0, 9.0], eps=[0.5, 1.0, 2.0], sigma=[1.0, 1.1, 1.3]),
])
def test_vmap_over_params_equals_loop(mesh, batch):
    pb = Params.create(**batch)
    assert pb.shape == (3,)
    x = jnp.asarray(random_config(mesh, 5, z_min=1.2))
    batched = jax.jit(jax.vmap(a.PAPER_SCENE.energy, in_axes=(None, 0, None)))(x, pb, mesh)
    b_val, b_grad = jax.jit(jax.vmap(a.PAPER_SCENE.value_and_grad,
                                     in_axes=(None, 0, None)))(x, pb, mesh)
    assert batched.shape == (3,) and b_grad.shape == (3,) + x.shape
    singles = []
    for i in range(3):
        pi = pb[i]
        single = float(compiled(a.PAPER_SCENE, mesh, "energy")(x, pi))
        singles.append(single)
        assert float(batched[i]) == pytest.approx(single, rel=1e-12, abs=0)
        s_val, s_grad = compiled(a.PAPER_SCENE, mesh, "vag")(x, pi)
        assert float(b_val[i]) == pytest.approx(float(s_val), rel=1e-12, abs=0)
        assert float(jnp.max(jnp.abs(b_grad[i] - s_grad))) <= 1e-12 * _grad_scale(s_grad)
        expected = ref.energies(np.asarray(x), mesh, float(pi.C_s), float(pi.C_b),
                                float(pi.eps), float(pi.sigma))
        assert single == pytest.approx(sum(expected.values()), rel=1e-11)
    assert len(set(singles)) == 3  # the batch really differs point to point


# --------------------------------------------------------------------- scenes


def _flat_inputs(x, p):
    """[(name, leaf)] of the flattened (x, params) arguments, in jaxpr invar order."""
    leaves, _ = jax.tree_util.tree_flatten_with_path((x, p))
    names = []
    for path, _ in leaves:
        last = path[-1]
        names.append(getattr(last, "name", None) or "x")
    return names


def _uses(jaxpr, var) -> bool:
    """Whether ``var`` (an invar of ``jaxpr``) influences anything, looking into sub-jaxprs."""
    if any(v is var for v in jaxpr.outvars):
        return True
    for eqn in jaxpr.eqns:
        positions = [i for i, v in enumerate(eqn.invars) if v is var]
        if not positions:
            continue
        inner = eqn.params.get("jaxpr")
        if eqn.primitive.name in ("jit", "pjit") and inner is not None:
            inner = getattr(inner, "jaxpr", inner)
            if any(_uses(inner, inner.invars[i]) for i in positions):
                return True
            continue
        return True  # any other primitive: used
    return False


def _primitives(jaxpr):
    """All equations, recursively through sub-jaxprs."""
    for eqn in jaxpr.eqns:
        yield eqn
        for value in eqn.params.values():
            for sub in (value if isinstance(value, (tuple, list)) else (value,)):
                inner = getattr(sub, "jaxpr", None)
                if inner is not None and hasattr(inner, "eqns"):
                    yield from _primitives(inner)
                elif hasattr(sub, "eqns"):
                    yield from _primitives(sub)


def _used_params(scene, mesh, method="energy"):
    x = jnp.asarray(random_config(mesh, 0))
    p = params()
    fn = getattr(scene, method)
    closed = jax.make_jaxpr(lambda x, p: fn(x, p, mesh))(x, p)
    names = _flat_inputs(x, p)
    assert names == ["x", "C_s", "C_b", "eps", "sigma"]
    jaxpr = closed.jaxpr
    return {n for n, v in zip(names, jaxpr.invars) if _uses(jaxpr, v)}, jaxpr


def _adhesion_powers(jaxpr):
    return [e for e in _primitives(jaxpr)
            if e.primitive.name == "pow"
            or (e.primitive.name == "integer_pow" and abs(e.params.get("y", 0)) in (3, 4, 12))]


def test_scene_with_only_stretching_evaluates_only_stretching(small_mesh):
    scene = Scene((Stretching(),))
    p = params()
    x = jnp.asarray(random_config(small_mesh, 1))
    assert scene.names == ("E_s",)
    assert float(scene.energy(x, p, small_mesh)) == float(Stretching().energy(x, p, small_mesh))
    assert set(scene.components(x, p, small_mesh)) == {"E_s"}
    value, grad = scene.value_and_grad(x, p, small_mesh)
    s_value, s_grad = Stretching().value_and_grad(x, p, small_mesh)
    assert float(value) == float(s_value)
    assert bool(jnp.all(grad == s_grad))
    assert not scene.needs_positive_z
    for method in ("energy", "value_and_grad"):
        used, _ = _used_params(scene, small_mesh, method)
        assert used == {"x", "C_s"}, method


def test_scene_without_adhesion_does_not_trace_adhesion(small_mesh):
    p = params()
    x = jnp.asarray(random_config(small_mesh, 1))
    elastic = Scene((Stretching(), Bending()))
    e = float(elastic.energy(x, p, small_mesh))
    assert e == pytest.approx(float(Stretching().energy(x, p, small_mesh))
                              + float(Bending().energy(x, p, small_mesh)), rel=1e-14)
    for method in ("energy", "value_and_grad"):
        used, jaxpr = _used_params(elastic, small_mesh, method)
        assert used == {"x", "C_s", "C_b"}, method  # eps and sigma never enter
        paper_used, paper_jaxpr = _used_params(a.PAPER_SCENE, small_mesh, method)
        assert paper_used == {"x", "C_s", "C_b", "eps", "sigma"}, method  # the check can fail
        assert len(list(_primitives(jaxpr))) < len(list(_primitives(paper_jaxpr)))
    # The 12-3 powers of eq. (3) are absent without Adhesion, present with it.
    _, jaxpr = _used_params(elastic, small_mesh, "energy")
    _, paper_jaxpr = _used_params(a.PAPER_SCENE, small_mesh, "energy")
    assert _adhesion_powers(jaxpr) == []
    assert _adhesion_powers(paper_jaxpr) != []


def test_scene_rejects_empty_and_duplicate_terms():
    with pytest.raises(ValueError):
        Scene(())
    with pytest.raises(ValueError, match="E_s"):
        Scene((Stretching(), Stretching()))


def test_params_create_inside_jit_vmap_and_grad(small_mesh):
    x = a.initial_positions(small_mesh, 0, 0.02)
    scene = a.PAPER_SCENE

    def energy(cs, cb):
        return scene.energy(x, Params.create(cs, cb), small_mesh)

    cb = jnp.array([2.0, 9.0])
    got = jax.jit(jax.vmap(lambda c: energy(150.0, c)))(cb)
    want = [float(energy(150.0, float(c))) for c in cb]
    np.testing.assert_allclose(got, want, rtol=1e-12)
    # E is linear in C_s: dE/dC_s = E_s / C_s
    e_s = float(a.bead_energies(x, Params.create(150.0, 9.0), small_mesh)["E_s"].sum())
    np.testing.assert_allclose(jax.grad(energy)(150.0, 9.0), e_s / 150.0, rtol=1e-10)
    # a traced batch broadcasts with concrete constants, and still refuses non-real tracers
    shapes = jax.jit(lambda c: Params.create(c, 9.0, eps=[1.0, 2.0]).C_b)(jnp.ones(2))
    assert shapes.shape == (2,)
    with pytest.raises(ValueError, match="C_s must be real"):
        jax.jit(lambda c: Params.create(c, 9.0).C_s)(jnp.array(True))
