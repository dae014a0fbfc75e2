"""Bad input through every public entry point and the CLI (docs/guide/extremes.md).

Each case must raise ValueError naming the offending value *before anything
is traced or compiled*. That is proved, not timed: JAX's caches are cleared
before each call and a jax.monitoring listener counts every jaxpr trace and
backend compilation during it; the count must be zero. (Clearing the caches
makes even a cached eager ``jnp`` op in a validation path show up.)

The CLI cases run ``cli.main(argv)`` in-process under the same counter and
check the exit status 2 and a single stderr line "adhesive-shell: error: ...";
two subprocess runs check that the real program prints no traceback.
"""

import os
import subprocess
import sys

import jax
import matplotlib
import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell import archive, cli, implicit, observables, plot, solve
from adhesive_shell import fitting as fit
from adhesive_shell import neb, stability, sweep, transition
from adhesive_shell.mesh import MAX_NU
from adhesive_shell.paper import draw_figure3, draw_figure4, draw_figure5, figure2, figure4
from adhesive_shell.paper import reproduce
from adhesive_shell.sweep import branch_study, branches

matplotlib.use("Agg")

_EVENTS = []


def _listener(event, duration, **kwargs):
    if event.startswith("/jax/core/compile/"):
        _EVENTS.append(event)


@pytest.fixture(scope="module", autouse=True)
def compile_listener():
    jax.monitoring.register_event_duration_secs_listener(_listener)
    yield
    jax.monitoring.unregister_event_duration_listener(_listener)


def raises_before_compiling(call, match):
    """``call()`` raises ValueError matching ``match`` with no trace or compilation."""
    jax.clear_caches()
    del _EVENTS[:]
    with pytest.raises(ValueError, match=match) as info:
        call()
    assert not _EVENTS, f"compiled before raising: {_EVENTS}"
    return str(info.value)


def test_the_counter_sees_a_compilation():
    # The proof is only as good as the listener: it must see a real compile.
    jax.clear_caches()
    del _EVENTS[:]
    jax.jit(lambda x: x * 2.0)(np.ones(3))
    assert any("backend_compile" in e for e in _EVENTS)


M = a.icosphere(2, 0.75)  # 42 beads; NumPy only, nothing compiled
P = a.Params.create(150.0, 9.0)
X = a.initial_positions(M)


def _bad_x():
    """(x0 value, what the message must say) for every kind of bad positions."""
    return [
        (X.astype(np.int64), "floating-point"),
        (X + 1j, "floating-point"),
        (X.astype(bool), "floating-point"),
        (X[:-1], r"shape \(\.\.\., 42, 3\)"),
        (X[:, :2], r"shape \(\.\.\., 42, 3\)"),
        (X[0], r"shape"),
        (np.where(np.arange(42)[:, None] == 3, np.nan, X), "non-finite"),
        (np.where(np.arange(42)[:, None] == 3, np.inf, X), "non-finite"),
        (_set(X, 5, 2, 0.0), r"bead \(5,\) .*z=0\.0"),
        (_set(X, 7, 2, -0.5), r"bead \(7,\) .*z=-0\.5"),
        ("positions", "real numbers|floating-point"),
        ([[1, 2, 3]], "floating-point"),
    ]


def _set(x, i, k, v):
    y = np.array(x, copy=True)
    y[i, k] = v
    return y


# ---------------------------------------------------------------- mesh, params

@pytest.mark.parametrize("kwargs, match", [
    (dict(nu=0), "nu=0"), (dict(nu=-3), "nu=-3"), (dict(nu=2.5), "nu=2.5"),
    (dict(nu=9.0), "nu=9.0"), (dict(nu=True), "nu=True"), (dict(nu="9"), "nu='9'"),
    (dict(nu=MAX_NU + 1), f"nu={MAX_NU + 1}"), (dict(nu=10 ** 6), "nu=1000000"),
    (dict(radius=0.0), "radius=0.0"), (dict(radius=-1.0), "radius=-1.0"),
    (dict(radius=np.nan), "radius=nan"), (dict(radius=np.inf), "radius=inf"),
    (dict(radius=None), "radius=None"), (dict(radius="0.75"), "radius='0.75'"),
    (dict(radius=1j), "radius=1j"), (dict(orientation="top"), "orientation='top'"),
])
def test_icosphere(kwargs, match):
    raises_before_compiling(lambda: a.icosphere(**{"nu": 2, **kwargs}), match)


@pytest.mark.parametrize("kwargs, match", [
    (dict(C_s=-1.0), "C_s=-1.0"), (dict(C_s=0.0), "C_s=0.0"), (dict(C_s=np.nan), "C_s=nan"),
    (dict(C_s=np.inf), "C_s=inf"), (dict(C_s=1 + 2j), "C_s"), (dict(C_s="150"), "C_s"),
    (dict(C_s=None), "C_s"), (dict(C_s=True), "C_s"), (dict(C_b=0.0), "C_b=0.0"),
    (dict(C_b=[1.0, -2.0]), "C_b=-2.0"), (dict(eps=-1.0), "eps=-1.0"),
    (dict(eps=np.nan), "eps=nan"), (dict(sigma=0.0), "sigma=0.0"),
    (dict(sigma=np.inf), "sigma=inf"),
    (dict(C_s=[1.0, 2.0], C_b=[1.0, 2.0, 3.0]), "do not broadcast"),
    (dict(dtype="int32"), "dtype='int32'"), (dict(dtype="nonsense"), "dtype='nonsense'"),
])
def test_params(kwargs, match):
    raises_before_compiling(lambda: a.Params.create(**{"C_s": 150.0, "C_b": 9.0, **kwargs}),
                            match)


# ---------------------------------------------------------------- relax & co.

@pytest.mark.parametrize("kwargs, match", [
    (dict(params={"C_s": 1.0}), "params must be an adhesive_shell.Params"),
    (dict(params=a.Params(C_s=np.asarray(-1.0), C_b=np.asarray(9.0), eps=np.asarray(1.0),
                          sigma=np.asarray(1.0))), "C_s=-1.0"),
    (dict(mesh="icosphere"), "mesh must be an adhesive_shell.Mesh"),
    (dict(scene=[a.Stretching()]), "scene must be an adhesive_shell.Scene"),
    (dict(tol=0.0), "tol"), (dict(tol=-1e-6), "tol=-1e-06"), (dict(tol=np.nan), "tol=nan"),
    (dict(tol=np.inf), "tol=inf"), (dict(tol="1e-6"), "tol='1e-6'"),
    (dict(max_iterations=0), "max_iterations=0"), (dict(max_iterations=-5), "max_iterations=-5"),
    (dict(max_iterations=2.5), "max_iterations=2.5"), (dict(solver="newton"), "solver='newton'"),
    (dict(dtype="int32"), "dtype='int32'"), (dict(dtype="float16"), "dtype='float16'"),
    (dict(seed=-1), "seed=-1"), (dict(seed=1.5), "seed=1.5"),
    (dict(perturbation=-1.0), "perturbation=-1.0"), (dict(perturbation=np.nan), "perturbation"),
    (dict(foo=1), "unknown solver option.*foo"), (dict(history=0), "history=0"),
    (dict(max_step=0.0), "max_step"), (dict(c1=0.7), "c1=0.7"), (dict(c2=2.0), "c2=2.0"),
    (dict(x0=np.stack([X, X, X])), r"x0 batch shape \(3,\)"),
])
def test_relax(kwargs, match):
    args = dict(params=P, mesh=M)
    args.update(kwargs)
    raises_before_compiling(lambda: a.relax(args.pop("params"), **args), match)


@pytest.mark.parametrize("x0, match", _bad_x())
def test_relax_bad_start(x0, match):
    raises_before_compiling(lambda: a.relax(P, M, x0=x0), match)


@pytest.mark.parametrize("kwargs, match", [
    (dict(mesh=None), "mesh"), (dict(seed=-1), "seed=-1"), (dict(seed=True), "seed=True"),
    (dict(perturbation=np.inf), "perturbation=inf"), (dict(sigma=0.0), "sigma=0.0"),
    (dict(sigma=np.nan), "sigma=nan"),
])
def test_initial_positions(kwargs, match):
    args = dict(mesh=M)
    args.update(kwargs)
    raises_before_compiling(lambda: a.initial_positions(**args), match)


@pytest.mark.parametrize("call, match", [
    (lambda: a.default_tol("int32"), "dtype='int32'"),
    (lambda: a.default_tol("nonsense"), "dtype='nonsense'"),
    (lambda: solve.resolve_dtype("complex64"), "dtype='complex64'"),
    (lambda: solve.solver_config(np.float64, solver="bfgs"), "solver='bfgs'"),
    (lambda: solve.solver_config(np.float64, tol=-1.0), "tol=-1.0"),
    (lambda: a.optim.SolverConfig(stall_iterations=0), "stall_iterations=0"),
    (lambda: a.optim.SolverConfig(max_linesearch=1), "max_linesearch=1"),
    (lambda: a.optim.minimise("f", np.zeros(3)), "fn must be callable"),
    (lambda: a.optim.minimise(lambda x, _: (x @ x, 2 * x), np.zeros((2, 2))),
     r"1-d float.*\(2, 2\)"),
    (lambda: a.optim.minimise(lambda x, _: (x @ x, 2 * x), np.zeros(3, int)), "1-d float"),
    (lambda: a.optim.minimise(lambda x, _: (x @ x, 2 * x), np.zeros(3), config={"tol": 1}),
     "SolverConfig"),
    (lambda: a.optim.minimise(lambda x, _: (x @ x, 2 * x), np.zeros(3), a.optim.SolverConfig()),
     "config is keyword-only"),
])
def test_solver_helpers(call, match):
    raises_before_compiling(call, match)


# ---------------------------------------------------------------- sweeps

@pytest.mark.parametrize("kwargs, match", [
    (dict(protocol="sideways"), "protocol"), (dict(cs_values=[]), "C_s grid must not be empty"),
    (dict(cb_values=[]), "C_b grid must not be empty"),
    (dict(cb_values=[2.0, 5.0, 2.0]), "repeated value C_b=2.0"),
    (dict(cs_values=[100.0, 100.0]), "repeated value C_s=100.0"),
    (dict(cs_values=[[100.0], [200.0]]), "C_s grid must be 1-d"),
    (dict(cs_values=[-1.0]), "C_s=-1.0"), (dict(cb_values=[np.nan]), "C_b=nan"),
    (dict(cs_values=["a"]), "C_s grid"), (dict(cb_values=[1j]), "C_b grid"),
    (dict(eps=-1.0), "eps=-1.0"), (dict(sigma=0.0), "sigma=0.0"),
    (dict(rows_per_chunk=0), "rows_per_chunk=0"), (dict(rows_per_chunk=1.5), "rows_per_chunk"),
    (dict(mesh=object()), "mesh must be"), (dict(tol=0.0), "tol"),
    (dict(max_iterations=0), "max_iterations=0"), (dict(seed=-3), "seed=-3"),
    (dict(progress="yes"), "progress must be True, False, None or a callable"),
    (dict(dtype="float16"), "dtype"),
])
def test_phase_diagram(kwargs, match):
    args = dict(cs_values=[100.0], cb_values=[2.0, 5.0], protocol="down", mesh=M)
    args.update(kwargs)
    raises_before_compiling(lambda: sweep.phase_diagram(**args), match)


def test_phase_diagram_out_dir_is_a_file(tmp_path):
    path = tmp_path / "file"
    path.write_text("x")
    raises_before_compiling(lambda: sweep.phase_diagram([100.0], [2.0], mesh=M, out_dir=path),
                            "out_dir is not a directory")


@pytest.mark.parametrize("protocols, match", [((), "protocol"), (("down", "left"), "left")])
def test_phase_diagrams(protocols, match):
    raises_before_compiling(lambda: sweep.phase_diagrams([100.0], [2.0], protocols, mesh=M),
                            match)


@pytest.mark.parametrize("text", ["", "a,b", "1:2", "3:1:1", "1:5:0", "1:inf:1", "1:5:-1"])
def test_parse_values(text):
    raises_before_compiling(lambda: sweep.parse_values(text, "--cb"), "--cb")


def test_save_phase(tmp_path):
    raises_before_compiling(lambda: sweep.save_phase(tmp_path / "p.npz", {"E_tot": 1}),
                            "diagram must be")


def _branch(n=3, **changes):
    d = {k: np.zeros(n) for k in ("H_over_R", "Delta", "E_s", "E_b", "W", "E_tot")}
    d.update(converged=np.ones(n, bool), shape_class=np.array(["b"] * n))
    d.update(changes)
    return d


@pytest.mark.parametrize("call, match", [
    (lambda: transition.branch_transition([3.0, 2.0, 1.0], _branch(), _branch()), "increasing"),
    (lambda: transition.branch_transition([1.0, 1.0, 2.0], _branch(), _branch()), "increasing"),
    (lambda: transition.branch_transition([1.0, np.nan, 2.0], _branch(), _branch()), "cb"),
    (lambda: transition.branch_transition([1.0, 2.0, 3.0], [], _branch()), "down must be"),
    (lambda: transition.branch_transition([1.0, 2.0, 3.0], _branch(), {"E_tot": 1}), "lacks"),
    (lambda: transition.branch_transition([1.0, 2.0], _branch(), _branch()), r"shape \(2,\)"),
    (lambda: transition.critical_point([100.0], [{}], n_fit=1), "n_fit"),
    (lambda: transition.critical_point([100.0], [{}], n_fit=2.5), "n_fit=2.5"),
    (lambda: transition.critical_point([100.0, 200.0], [{}]), "one transition per C_s row"),
])
def test_transition(call, match):
    raises_before_compiling(call, match)


@pytest.mark.parametrize("call, match", [
    (lambda: figure2(nu=0), "nu=0"), (lambda: figure2(nu=2, radius=-1.0), "radius=-1.0"),
    (lambda: figure2(nu=2, tol=0.0), "tol"), (lambda: figure2(nu=2, orientation="up"), "up"),
    (lambda: figure2(nu=2, extra_orientation="x"), "'x'"),
    (lambda: branch_study([-100.0], [2.0, 3.0], M), "C_s=-1"),
    (lambda: branch_study([100.0], [2.0, 2.0], M), "repeated value C_b=2.0"),
    (lambda: draw_figure4({"C_s": np.array([100.0])}, 300.0), "no row C_s=300"),
    (lambda: draw_figure3({"C_s": np.array([100.0])}, [260.0]), "no row C_s=260"),
    (lambda: draw_figure5({"C_s": np.array([100.0])}, [900.0]), "no row C_s=900"),
    (lambda: figure4(-300.0, [2.0, 3.0], M), "C_s=-300.0"),
    (lambda: figure4(300.0, [2.0, 3.0], M, max_iterations=0), "max_iterations=0"),
    (lambda: branches([100.0], [2.0, 3.0], M, protocol_typo=1), "unexpected|protocol_typo"),
])
def test_figures(call, match):
    raises_before_compiling(call, match)


@pytest.mark.parametrize("kwargs, match", [
    (dict(cs_values=[-1.0]), "C_s=-1.0"), (dict(cb_values=[3.0, 3.0]), "repeated"),
    (dict(nu=0), "nu=0"), (dict(tol=0.0), "tol"), (dict(rows_per_chunk=0), "rows_per_chunk"),
    (dict(seed=-1), "seed=-1"), (dict(max_iterations=0), "max_iterations=0"),
])
def test_reproduce(tmp_path, kwargs, match):
    args = dict(cs_values=[300.0], cb_values=[2.0, 5.0], nu=2)
    args.update(kwargs)
    raises_before_compiling(lambda: reproduce(tmp_path / "out", **args), match)
    assert not (tmp_path / "out" / "figure2.png").exists()


def test_reproduce_out_dir_is_a_file(tmp_path):
    (tmp_path / "f").write_text("")
    raises_before_compiling(lambda: reproduce(tmp_path / "f", nu=2), "out_dir is not a directory")


# ---------------------------------------------------------------- implicit, stability, fit

@pytest.mark.parametrize("kwargs, match", [
    (dict(params=a.Params.create([1.0, 2.0], [1.0, 2.0])), "must be scalars"),
    (dict(params=(1.0, 2.0)), "params must be an adhesive_shell.Params"),
    (dict(linear_tol=0.0), "linear_tol"), (dict(linear_tol=1.0), "linear_tol"),
    (dict(linear_tol=np.nan), "linear_tol=nan"), (dict(linear_max_iterations=0), "linear_max"),
    (dict(linear_max_iterations=2.5), "linear_max_iterations=2.5"), (dict(tol=-1.0), "tol"),
    (dict(mesh=1), "mesh must be"), (dict(x0=X[:5]), "shape"), (dict(x0=np.stack([X, X])), "shape"),
    (dict(x0=_set(X, 0, 2, 0.0)), "substrate"), (dict(scene="paper"), "scene must be"),
])
def test_equilibrium(kwargs, match):
    args = dict(params=P, mesh=M)
    args.update(kwargs)
    raises_before_compiling(lambda: implicit.equilibrium(args.pop("params"), **args), match)


@pytest.mark.parametrize("kwargs, match", [
    (dict(names=("foo",)), "names"), (dict(names=()), "names"),
    (dict(params=a.Params.create([1.0, 2.0], [1.0, 2.0])), "must be scalars"),
    (dict(mesh="m"), "mesh must be"), (dict(linear_tol=-1.0), "linear_tol"),
    (dict(linear_max_iterations=0), "linear_max_iterations"),
    (dict(positions=np.stack([X, X])), r"shape \(42, 3\)"),
])
def test_sensitivity(kwargs, match):
    raises_before_compiling(_at_shape(implicit.sensitivity, kwargs), match)


def _at_shape(function, changes):
    """function(params, mesh, positions, **options) with P, M, X changed by ``changes``."""
    args = dict(params=P, mesh=M, positions=X)
    args.update(changes)
    return lambda: function(args.pop("params"), args.pop("mesh"), args.pop("positions"), **args)


@pytest.mark.parametrize("x, match", _bad_x())
def test_sensitivity_bad_positions(x, match):
    raises_before_compiling(lambda: implicit.sensitivity(P, M, x), match.replace("x0", "positions"))


@pytest.mark.parametrize("call, match", [
    (lambda: implicit.zero_modes(np.ones(3)), r"\(N, 3\)"),
    (lambda: a.optim.linear_cg(lambda v, _: v, X, tol=0.0, max_iterations=10,
                               modes=np.zeros((3, 42, 3))), "tol"),
    (lambda: a.optim.linear_cg(lambda v, _: v, X, tol=1e-8, max_iterations=0,
                               modes=np.zeros((3, 42, 3))), "max_iterations=0"),
    (lambda: a.optim.linear_cg(lambda v, _: v, X, tol=1e-8, max_iterations=10,
                               modes=np.zeros((3, 5, 3))), "modes"),
])
def test_implicit_helpers(call, match):
    raises_before_compiling(call, match)


@pytest.mark.parametrize("kwargs, match", [
    (dict(k=0), "k=0"), (dict(k=2.5), "k=2.5"), (dict(k=True), "k=True"),
    (dict(k=50, iterations=40), "k=50"), (dict(iterations=0), "iterations=0"),
    (dict(iterations=10 ** 6), "iterations=1000000"), (dict(seed=-1), "seed=-1"),
    (dict(params=a.Params.create([1.0, 2.0], [1.0, 2.0])), "must be scalars"),
    (dict(params="P"), "params must be"), (dict(mesh=None), "mesh must be"),
    (dict(scene=None), "scene must be"),
])
def test_lowest_modes(kwargs, match):
    raises_before_compiling(_at_shape(stability.lowest_modes, kwargs), match)


@pytest.mark.parametrize("x, match", _bad_x())
def test_lowest_modes_bad_positions(x, match):
    raises_before_compiling(lambda: stability.lowest_modes(P, M, x, k=2, iterations=10), match)


def _other_x():
    """A second valid shape of M (a different one: X shifted up)."""
    return X + np.array([0.0, 0.0, 0.1])


@pytest.mark.parametrize("kwargs, match", [
    (dict(n_images=2), "n_images=2"), (dict(n_images=2.5), "n_images=2.5"),
    (dict(n_images=True), "n_images=True"), (dict(tol=0.0), "tol=0.0"),
    (dict(tol=-1e-3), "tol=-0.001"), (dict(tol=np.nan), "tol"),
    (dict(spring=0.0), "spring=0.0"), (dict(spring=np.inf), "spring"),
    (dict(max_iterations=0), "max_iterations=0"), (dict(climb_tol=-1.0), "climb_tol=-1.0"),
    (dict(max_move=0.0), "max_move=0.0"), (dict(end_tol=0.0), "end_tol=0.0"),
    (dict(chunk=0), "chunk=0"), (dict(progress=3), "progress"),
    (dict(params=a.Params.create([1.0, 2.0], [1.0, 2.0])), "must be scalars"),
    (dict(params="P"), "params must be"), (dict(mesh=None), "mesh must be"),
    (dict(scene=None), "scene must be"),
    (dict(x_a=np.stack([X, X])), r"x_a must have shape \(42, 3\)"),
    (dict(x_b=X[:-1]), r"x_b must have shape \(\.\.\., 42, 3\)"),
    (dict(x_b=_set(X, 4, 2, 0.0)), r"bead \(4,\) of x_b .*z=0\.0"),
    (dict(x_a=_set(X, 2, 2, -1.0)), r"bead \(2,\) of x_a .*z=-1\.0"),
    (dict(x_a=np.where(np.arange(42)[:, None] == 3, np.nan, X)), "x_a has a non-finite"),
    (dict(x_b=X.astype(np.int64)), "x_b must be an array of floating-point"),
    (dict(via=X[:, :2]), "via must have shape"), (dict(x_b=X), "same shape"),
])
def test_minimum_energy_path(kwargs, match):
    args = dict(params=P, mesh=M, x_a=X, x_b=_other_x())
    args.update(kwargs)
    raises_before_compiling(lambda: neb.minimum_energy_path(
        args.pop("params"), args.pop("mesh"), args.pop("x_a"), args.pop("x_b"), **args), match)


def _quadratic(x, args):
    return 0.5 * (x * x).sum(), x


@pytest.mark.parametrize("kwargs, match", [
    (dict(images=np.zeros((2, 3))), "n_images >= 3"), (dict(images=np.zeros(5)), "shape"),
    (dict(images=np.zeros((5, 2), dtype=np.int64)), "floating-point"),
    (dict(images=np.full((5, 2), np.nan)), "non-finite"),
    (dict(value_and_grad="f"), "value_and_grad must be callable"),
    (dict(feasible=1.0), "feasible must be callable"), (dict(project="p"), "project"),
    (dict(tol=0.0), "tol=0.0"), (dict(spring=-1.0), "spring=-1.0"),
    (dict(dt_max=0.0), "dt_max=0.0"), (dict(max_iterations=1.5), "max_iterations=1.5"),
])
def test_nudged_elastic_band(kwargs, match):
    args = dict(value_and_grad=_quadratic, images=np.linspace([0.0, 0.0], [1.0, 1.0], 5))
    args.update(kwargs)
    raises_before_compiling(lambda: neb.nudged_elastic_band(
        args.pop("value_and_grad"), args.pop("images"), **args), match)


@pytest.mark.parametrize("target, match", [
    ({}, "empty"), ({"foo": 1.0}, "unknown observable 'foo'"),
    ({"H_over_R": np.nan}, "H_over_R"), ({"H_over_R": 3.0}, "H_over_R=3.0"),
    ({"Delta": -0.1}, "Delta=-0.1"), ({"Delta": (0.1, 0.0)}, "uncertainty of Delta"),
    ({"Delta": (0.1,)}, "pair"), ({"H_over_R": None}, "H_over_R=None"),
    ({"H_over_R": "0.2"}, "H_over_R='0.2'"), ({"contact_radius": np.inf}, "contact_radius"),
    (np.ones((10, 2)), r"\(M, 3\)"), (np.ones((2, 3)), "M >= 3"),
    (np.where(np.arange(10)[:, None] == 4, np.nan, np.ones((10, 3))), "row 4"),
    (np.ones((10, 3)) + 1j, "real numbers"), (-np.ones((10, 3)), "below the substrate"),
    ("cloud.npy", "real numbers"),
])
def test_fit_target(target, match):
    raises_before_compiling(lambda: fit.fit(target, M), match)


@pytest.mark.parametrize("kwargs, match", [
    (dict(starts=[]), "starts"), (dict(starts=[(1.0, 2.0, 3.0)]), "starts"),
    (dict(starts=[(-100.0, 2.0)]), "C_s=-100.0"), (dict(eps=-1.0), "eps=-1.0"),
    (dict(sigma=np.nan), "sigma=nan"), (dict(tol=0.0), "tol"),
    (dict(max_iterations=0), "max_iterations=0"), (dict(rtol=-1.0), "rtol=-1.0"),
    (dict(seed=-2), "seed=-2"), (dict(mesh=[]), "mesh must be"),
])
def test_fit_settings(kwargs, match):
    raises_before_compiling(lambda: fit.fit({"H_over_R": 0.2}, **{"mesh": M, **kwargs}), match)


# ---------------------------------------------------------------- observables, files, plots

def _fake_relaxation(batch=()):
    z = np.zeros(batch)
    return solve.Relaxation(positions=np.broadcast_to(X, batch + X.shape), energies={},
                            E_tot=z, converged=z > 0, status=z.astype(int),
                            iterations=z.astype(int), n_evals=z.astype(int), max_grad=z,
                            params=P)


@pytest.mark.parametrize("call, match", [
    (lambda: a.observe({"positions": X}, M), "relaxation must be"),
    (lambda: a.observe(_fake_relaxation((2,)), a.icosphere(3, 0.75)), r"\(\.\.\., 92, 3\)"),
    (lambda: a.observe(_fake_relaxation(), "mesh"), "mesh must be"),
    (lambda: a.observables.classify(X[:10], M), r"shape \(\.\.\., 42, 3\)"),
    (lambda: a.observables.classify(np.stack([X, X]), M), "one shape"),
    (lambda: a.observables.classify(_set(X, 2, 0, np.nan), M), "non-finite"),
    (lambda: a.observables.classify(X.astype(int), M), "floating-point"),
    (lambda: a.observables.contact(X, M, sigma=0.0), "sigma=0.0"),
    (lambda: observables.ridge_spectrum(X[:, :2], M), "shape"),
    (lambda: a.observables.effective_thickness(-1.0, 1.0, 0.1), "C_s=-1.0"),
    (lambda: a.observables.effective_thickness(1.0, 1.0, 0.0), "mean_spring_length=0.0"),
    (lambda: a.observables.inertia_tensor(np.ones((5, 2))), r"\(\.\.\., N, 3\)"),
    (lambda: a.observables.asphericity(np.ones(3)), r"\(\.\.\., N, 3\)"),
    (lambda: a.observables.asphericity(np.ones((5, 3), int)), "float array"),
    (lambda: a.observables.indentation(X, -0.75), "radius"), (lambda: a.observables.indentation(X, 0.75, 0.0), "rest_height"),
])
def test_observables(call, match):
    raises_before_compiling(call, match)


@pytest.mark.parametrize("call, match", [
    (lambda: a.Scene(()), "at least one term"),
    (lambda: a.Scene((a.Stretching(), a.Stretching())), "distinct names"),
])
def test_scene(call, match):
    raises_before_compiling(call, match)


def test_save_shell_and_npz(tmp_path):
    raises_before_compiling(lambda: archive.save_shell(tmp_path / "s.npz", {"positions": X}, M,
                                                       {}), "relaxation must be")
    raises_before_compiling(lambda: archive.save_shell(tmp_path / "s.npz", _fake_relaxation(),
                                                       M, {"E_tot": 0.0}), "observables")
    raises_before_compiling(lambda: archive.write_npz_atomic(tmp_path, a=1), "file path")


def test_load_shell(tmp_path):
    raises_before_compiling(lambda: archive.load_shell(tmp_path / "missing.npz"), "not found")
    raises_before_compiling(lambda: archive.load_shell(tmp_path), "not found")
    (tmp_path / "empty.npz").write_bytes(b"")
    raises_before_compiling(lambda: archive.load_shell(tmp_path / "empty.npz"), "cannot read")
    (tmp_path / "junk.npz").write_bytes(b"\x00junk" * 10)
    raises_before_compiling(lambda: archive.load_shell(tmp_path / "junk.npz"), "cannot read")
    np.savez(tmp_path / "old.npz", format_version=0)
    raises_before_compiling(lambda: archive.load_shell(tmp_path / "old.npz"), "format_version=0")


@pytest.mark.parametrize("kwargs, match", [
    (dict(view="top"), "view='top'"), (dict(positions=X[:, :2]), "positions"),
    (dict(faces=np.asarray(M.faces) + 100), "bead indices"),
    (dict(faces=np.asarray(M.faces)[:, :2]), "faces"),
])
def test_draw_view(kwargs, match):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    args = dict(positions=X, faces=M.faces, view="side")
    args.update(kwargs)
    try:
        raises_before_compiling(lambda: plot.draw_view(ax, **args), match)
        if "view" not in kwargs:
            raises_before_compiling(lambda: plot.side_and_bottom(args["positions"],
                                                                 args["faces"]), match)
    finally:
        plt.close("all")


# ---------------------------------------------------------------- the CLI

def _cli(argv, capsys):
    jax.clear_caches()
    del _EVENTS[:]
    rc = cli.main(argv)
    captured = capsys.readouterr()
    assert not _EVENTS, f"compiled before refusing: {_EVENTS}"
    return rc, captured.err


def _assert_refused(rc, err, match):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert len(lines) == 1 and lines[0].startswith("adhesive-shell: error: "), err
    assert "Traceback" not in err
    import re

    assert re.search(match, lines[0]), lines[0]


@pytest.fixture
def files(tmp_path):
    paths = {}
    paths["empty_npy"] = tmp_path / "empty.npy"
    paths["empty_npy"].write_bytes(b"")
    paths["junk_npy"] = tmp_path / "junk.npy"
    paths["junk_npy"].write_bytes(b"not an npy file at all")
    paths["pickle_npy"] = tmp_path / "pickle.npy"
    np.save(paths["pickle_npy"], np.array([{"a": 1}], dtype=object), allow_pickle=True)
    paths["two_txt"] = tmp_path / "two.txt"
    np.savetxt(paths["two_txt"], np.ones((10, 2)))
    paths["cloud_npy"] = tmp_path / "cloud.npy"
    np.save(paths["cloud_npy"], np.random.default_rng(0).normal(size=(20, 3)))
    paths["nan_csv"] = tmp_path / "nan.csv"
    data = np.ones((10, 3))
    data[4, 1] = np.nan
    np.savetxt(paths["nan_csv"], data, delimiter=",")
    paths["text_txt"] = tmp_path / "text.txt"
    paths["text_txt"].write_text("x y z\n1 2 3\n")
    paths["pickle_npz"] = tmp_path / "pickle.npz"
    np.savez(paths["pickle_npz"], format_version=1, points=np.array([{"a": 1}], dtype=object))
    paths["cut_npz"] = tmp_path / "cut.npz"
    np.savez(tmp_path / "whole.npz", points=np.ones((50, 3)))
    paths["cut_npz"].write_bytes((tmp_path / "whole.npz").read_bytes()[:300])
    paths["shell_npz"] = tmp_path / "shell.npz"
    np.savez(paths["shell_npz"], format_version=1, positions=X, rest_positions=X,
             faces=np.asarray(M.faces))
    paths["file"] = tmp_path / "a_file"
    paths["file"].write_text("")
    paths["dir"] = tmp_path
    return {k: str(v) for k, v in paths.items()}


_OUT = "{dir}/out"
CLI_CASES = [
    (["relax", "--cs", "-1", "--cb", "2"], "C_s=-1.0"),
    (["relax", "--cs", "150", "--cb", "nan"], "C_b=nan"),
    (["relax", "--cs", "150", "--cb", "inf"], "C_b=inf"),
    (["relax", "--cs", "abc", "--cb", "2"], "--cs.*abc"),
    (["relax", "--cs", "150", "--cb", "2", "--eps", "-3"], "eps=-3.0"),
    (["relax", "--cs", "150", "--cb", "2", "--sigma", "0"], "sigma=0.0"),
    (["relax", "--cs", "150", "--cb", "2", "--nu", "0"], "nu=0"),
    (["relax", "--cs", "150", "--cb", "2", "--nu", "2.5"], "--nu.*2.5"),
    (["relax", "--cs", "150", "--cb", "2", "--nu", "100000"], "nu=100000"),
    (["relax", "--cs", "150", "--cb", "2", "--radius", "0"], "radius=0.0"),
    (["relax", "--cs", "150", "--cb", "2", "--tol", "0"], "tol"),
    (["relax", "--cs", "150", "--cb", "2", "--tol", "inf"], "tol=inf"),
    (["relax", "--cs", "150", "--cb", "2", "--max-iterations", "0"], "max-iterations"),
    (["relax", "--cs", "150", "--cb", "2", "--seed", "-1"], "seed"),
    (["relax", "--cs", "150", "--cb", "2", "--solver", "newton"], "--solver.*newton"),
    (["relax", "--cs", "150", "--cb", "2", "--dtype", "float16"], "--dtype.*float16"),
    (["relax", "--cs", "150", "--cb", "2", "--orientation", "up"], "--orientation"),
    (["relax", "--cb", "2"], "required.*--cs"),
    (["relax", "--cs", "150", "--cb", "2", "--bogus", "1"], "unrecognized.*--bogus"),
    (["relax", "--cs", "150", "--cb", "2", "--out", "{file}"], "--out is not a directory"),
    (["flatten"], "invalid choice.*flatten"),
    ([], "required"),
    (["figure2", "--nu", "0"], "nu=0"),
    (["figure2", "--tol", "-1"], "tol"),
    (["figure2", "--out", "{file}"], "--out is not a directory"),
    (["figure3", "--cs", "", "--nu", "2"], "--cs"),
    (["figure4", "--cb", "5:2:1", "--nu", "2"], "--cb"),
    (["figure4", "--cb", "2,2,3", "--nu", "2"], "repeated value C_b=2.0"),
    (["figure5", "--cs", "-100", "--nu", "2"], "C_s=-100.0"),
    (["figure3", "--rows-per-chunk", "0", "--nu", "2"], "rows-per-chunk"),
    (["phase-diagram", "--cs", "100", "--cb", "2", "--protocol", "left"], "--protocol"),
    (["phase-diagram", "--cs", "a", "--cb", "2"], "--cs"),
    (["phase-diagram", "--cs", "100", "--cb", "2", "--eps", "-1"], "eps=-1.0"),
    (["phase-diagram", "--cs", "100", "--cb", "2", "--rows-per-chunk", "0"], "rows-per-chunk"),
    (["phase-diagram", "--cb", "2"], "required.*--cs"),
    (["reproduce", "--cs", "-1"], "C_s=-1.0"),
    (["reproduce", "--cb", "3,3"], "repeated"),
    (["reproduce", "--nu", "0"], "nu=0"),
    (["reproduce", "--out", "{file}"], "--out is not a directory"),
    (["fit"], "fit needs a target: give a shape file .* or --observables NAME=VALUE"),
    (["fit", "{file}", "--observables", "H_R=0.2"], "not both: got a shape file and --obs"),
    (["fit", "--height-map", "{dir}/missing.npz"], "not found.*missing.npz"),
    (["fit", "--height-map", "{empty_npy}"], "cannot read.*empty.npy. as a height map"),
    (["fit", "--silhouette", "{dir}/missing.txt"], "not found.*missing.txt"),
    (["fit", "--observables", "H_R=0.2", "--start", "0,1"], "--start must be two positive"),
    (["fit", "{dir}/missing.npy"], "not found.*missing.npy"),
    (["fit", "{dir}"], "not found"),
    (["fit", "{empty_npy}"], "cannot read.*empty.npy"),
    (["fit", "{junk_npy}"], "cannot read.*junk.npy"),
    (["fit", "{pickle_npy}"], "cannot read.*pickle.npy"),
    (["fit", "{two_txt}"], r"\(M, 3\).*\(10, 2\)"),
    (["fit", "{cloud_npy}", "{two_txt}"], r"two.txt.*\(M, 3\).*\(10, 2\)"),
    (["fit", "{cloud_npy}", "--out", "{dir}/fits"], "--out keeps the fits of several shapes"),
    (["fit", "{cloud_npy}", "{cloud_npy}", "--observables", "H_R=0.2"], "not both"),
    (["fit", "{cloud_npy}", "--height-map", "{empty_npy}"], "cannot read.*empty.npy"),
    (["fit", "{nan_csv}"], "non-finite point: row 4"),
    (["fit", "{text_txt}"], "cannot read.*text.txt"),
    (["fit", "--observables", "H_R=abc"], "not a number.*H_R=abc"),
    (["fit", "--observables", "foo=1"], "foo=1"),
    (["fit", "--observables", "H_R=3"], "H_over_R=3.0"),
    (["fit", "--observables", ","], "empty"),
    (["fit", "--observables", "H_R=0.2", "--max-iterations", "0"], "max-iterations"),
    (["fit", "--observables", "H_R=0.2", "--workers", "0"], "--workers must be >= 1, got 0"),
    (["fit", "--observables", "H_R=0.2", "--nu", "0"], "nu=0"),
    (["fit", "--observables", "H_R=0.2", "--eps", "-1"], "eps=-1.0"),
    (["fit", "--observables", "H_R=0.2", "--json", "{dir}"], "--json is a directory"),
    (["fit", "{pickle_npz}"], "cannot read.*pickle.npz.*Python objects"),
    (["fit", "{cut_npz}"], "cannot read.*cut.npz.*not a complete .npz"),
    (["relax", "--cs", "150", "--cb", "2", "--export", "{dir}/s.stl"], "--export must end in"),
    (["relax", "--cs", "150", "--cb", "2", "--export", "{dir}"], "--export must end in"),
    (["phase-diagram", "--cs", "100", "--cb", "2", "--export", "{dir}/s.xyz"],
     "--export must end in"),
    (["compress", "--cs", "150", "--cb", "2", "--steps", "1"], "--steps"),
    (["compress", "--cs", "150", "--cb", "2", "--max-indentation", "2"], "--max-indentation"),
    (["compress", "--cs", "150", "--cb", "2", "--wall-eps", "0"], "--wall-eps"),
    (["compress", "--cs", "0", "--cb", "2"], "C_s=0.0"),
    (["export", "{dir}/missing.npz", "{dir}/o.vtu"], "not found.*missing.npz"),
    (["export", "{pickle_npz}", "{dir}/o.vtu"], "pickle.npz.*Python objects"),
    (["export", "{cut_npz}", "{dir}/o.vtu"], "cut.npz.*not a complete .npz"),
    (["export", "{empty_npy}", "{dir}/o.vtu"], "cannot read.*empty.npy"),
    (["export", "{shell_npz}", "{dir}/o.stl"], "OUTPUT must end in"),
    (["export", "{shell_npz}", "{dir}"], "OUTPUT must end in"),
]


@pytest.mark.parametrize("argv, match", CLI_CASES,
                         ids=[" ".join(c[0])[:50] or "no-args" for c in CLI_CASES])
def test_cli_refuses_with_one_line(argv, match, files, capsys):
    argv = [arg.format(**files) for arg in argv]
    needs_out = argv and argv[0] in ("relax", "figure2", "figure3", "figure4", "figure5",
                                     "phase-diagram", "reproduce", "compress") \
        and "--out" not in argv
    if needs_out:
        argv = argv + ["--out", _OUT.format(**files)]
    rc, err = _cli(argv, capsys)
    _assert_refused(rc, err, match)
    assert not os.path.exists(os.path.join(files["dir"], "out"))  # nothing written


def test_cli_program_exits_2_without_traceback(tmp_path):
    # The real program, for an argparse error (which argparse itself would
    # print as a usage block); tests/test_cli.py runs it for ValueErrors.
    env = dict(os.environ, PYTHONPATH=os.path.dirname(os.path.dirname(__file__)))
    proc = subprocess.run([sys.executable, "-m", "adhesive_shell.cli", "relax", "--cs", "150",
                           "--cb", "2", "--nu", "2.5", "--out", str(tmp_path / "x")],
                          capture_output=True, text=True, env=env, timeout=120)
    _assert_refused(proc.returncode, proc.stderr, "--nu.*2.5")
    assert not (tmp_path / "x").exists()
