"""Fitting (C_s, C_b) to shapes the package relaxed at known constants:
rotated, translated, resampled to another M, with noise; and to observables."""

import json

import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell import cli
from adhesive_shell.fitting import contact_radius, fit, observable_values, sample_cloud
from adhesive_shell.implicit import equilibrium
from adhesive_shell.optim import Status

MESH_NU = 5


@pytest.fixture(scope="module")
def mesh():
    return a.icosphere(MESH_NU, 0.75)


# Points sampled on the triangles, moved and noisy (the package's synthetic measurement).
_measured = sample_cloud


# Points of classes b, c, d on this coarser mesh (its L0 is larger, so the
# classes sit at other constants than on the paper's), away from transitions.
@pytest.mark.parametrize("cs, cb, expected_class", [(100.0, 4.0, "b"), (50.0, 2.0, "c"),
                                                    (150.0, 0.6, "d")])
def test_fit_recovers_constants_from_a_point_cloud(mesh, cs, cb, expected_class):
    rng = np.random.default_rng(int(cs * cb))
    # Plain L-BFGS: from the seeded start it reaches the polygon at (150, 0.6),
    # where the preconditioned default reaches a ring (both minima).
    x, ok = equilibrium(a.Params.create(cs, cb), mesh, tol=1e-9, precondition="none")
    assert bool(ok)
    assert a.observables.classify(np.asarray(x), mesh)[0] == expected_class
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


def test_a_trial_step_near_the_seeded_state_skips_the_seeded_relaxation(mesh, monkeypatch):
    """A trial step within SEEDED_MOVE of constants where the seeded start
    gave the accepted state relaxes from the accepted state alone: from a
    start 10% off, every trial step of a fit of observables lies that near
    the start, which was relaxed from the seeded start, so the fit relaxes
    from the seeded start at most once (the start itself), against once per
    trial step with SEEDED_MOVE = 0; the same constants, the two candidates
    being the same state there."""
    from adhesive_shell import fitting

    x, ok = equilibrium(a.Params.create(100.0, 4.0), mesh, tol=1e-9)
    obs = {k: float(v) for k, v in observable_values(x, mesh).items()}
    target = {"H_over_R": (obs["H_over_R"], 1e-5), "Delta": (obs["Delta"], 1e-3 * obs["Delta"]),
              "contact_radius": (obs["contact_radius"], 1e-4)}
    seeded = []
    real = fitting.equilibrium

    def counting(*args, **kwargs):
        seeded.append(kwargs.get("x0") is None)
        return real(*args, **kwargs)

    monkeypatch.setattr(fitting, "equilibrium", counting)
    options = dict(starts=[(110.0, 3.7)], profile=False, progress=False, workers=1)
    near = fit(target, mesh, **options)
    n_near, trials_near = sum(seeded), len(seeded)
    seeded.clear()
    monkeypatch.setattr(fitting, "SEEDED_MOVE", 0.0)
    every = fit(target, mesh, **options)
    assert near.converged and every.converged
    assert n_near <= 1 and trials_near >= 3
    assert sum(seeded) >= len(seeded) // 2 >= 2  # a seeded and a warm one per trial step
    for name in ("C_s", "C_b"):
        assert (abs(getattr(near, name) - getattr(every, name))
                <= 1e-3 * getattr(near, f"{name}_std")), name


def test_one_observable_cannot_pin_two_constants(mesh):
    x, _ = equilibrium(a.Params.create(100.0, 4.0), mesh, tol=1e-9)
    target = {"H_over_R": float(observable_values(x, mesh)["H_over_R"])}
    result = fit(target, mesh, starts=[(130.0, 3.3)], max_iterations=5)
    assert not np.isfinite(result.C_s_std) and "not both determined" in result.message


def test_contact_radius_is_close_to_the_contact_analysis(mesh):
    x, _ = equilibrium(a.Params.create(100.0, 4.0), mesh, tol=1e-8)
    hard = a.observables.contact(np.asarray(x), mesh)["radius"]
    assert abs(float(contact_radius(x)) - hard) < 0.1 * hard


@pytest.mark.parametrize("target, match", [
    (np.zeros((5, 2)), "shape"), (np.array([[0, 0, np.nan]] * 4), "non-finite"),
    ({"H_over_R": 3.0}, "range"), ({"Delta": -0.1}, "range"), ({"volume": 1.0}, "unknown"),
    ({}, "empty"), ({"H_over_R": (0.1, 0.0)}, "uncertainty")])
def test_bad_targets(mesh, target, match):
    with pytest.raises(ValueError, match=match):
        fit(target, mesh)


def test_cli_fit_json_and_errors(tmp_path, mesh, monkeypatch):
    x, _ = equilibrium(a.Params.create(100.0, 4.0), mesh, tol=1e-9)
    path = tmp_path / "shape.npy"
    np.save(path, np.asarray(x)[::2])
    out = tmp_path / "fit.json"
    rc = cli.main(["fit", str(path), "--nu", str(MESH_NU), "--json", str(out),
                   "--max-iterations", "2"])
    record = json.loads(out.read_text())
    assert {"C_s", "C_b", "C_s_std", "C_b_std", "converged", "loss", "C_s_interval",
            "C_b_interval", "C_s_identified", "C_b_identified", "profile"} <= set(record)
    # 2 iterations are too few: the fit stops at its limit, says so, exits 1.
    assert not record["converged"] and "iteration limit" in record["message"] and rc == 1
    for name in ("C_s", "C_b"):
        lo, hi = record[f"{name}_interval"]          # an open side is null
        assert lo is not None and lo <= record[name] and (hi is None or record[name] <= hi)
        assert isinstance(record[f"{name}_identified"], bool)
    assert record["profile"]["delta_loss"] > 0
    # A given start that finds no fit (one iteration): by default the fit
    # falls back on the default starts (fit's test of it:
    # test_given_starts_without_a_converged_fit_fall_back_on_the_default_starts);
    # --no-fallback keeps to the given start.
    # (No hops here: the command line has no option for them, and they would
    # only add time.)
    assert cli._parser().parse_args(["fit", str(path)]).fallback is True
    real_fit = a.fitting.fit
    monkeypatch.setattr(a.fitting, "fit", lambda *args, **kw: real_fit(*args, **kw, hops=0))
    assert cli.main(["fit", str(path), "--nu", str(MESH_NU), "--json", str(out), "--start",
                     "130,3.3", "--max-iterations", "1", "--no-profile", "--workers", "1",
                     "--no-fallback"]) == 1
    record = json.loads(out.read_text())
    assert [s["start_C_s"] for s in record["starts"]] == [130.0]
    assert not record["starts"][0]["fallback"]
    monkeypatch.undo()
    bad = tmp_path / "bad.npy"
    np.save(bad, np.zeros((4, 2)))
    assert cli.main(["fit", str(bad)]) == 2
    assert cli.main(["fit", "--observables", "H_R=5"]) == 2
    assert cli.main(["fit", str(tmp_path / "missing.npy")]) == 2


def test_cli_fit_of_several_shapes_reports_the_population_and_resumes(tmp_path, mesh, capsys,
                                                                      monkeypatch):
    """``fit A B --out DIR``: each shape's fit and the population's statistics,
    printed and in the JSON; a rerun loads the stored fits (the same record)."""
    paths = []
    for cs in (90.0, 110.0):
        x, _ = equilibrium(a.Params.create(cs, 4.0), mesh, tol=1e-9)
        paths.append(str(tmp_path / f"shape_{cs:g}.npy"))
        np.save(paths[-1], np.asarray(x)[::2])
    argv = ["fit", *paths, "--nu", str(MESH_NU), "--start", "100,4", "--no-profile",
            "--max-iterations", "3", "--workers", "1", "--out", str(tmp_path / "run"),
            "--json", str(tmp_path / "pop.json"), "--no-progress"]
    rc = cli.main(argv)
    text = capsys.readouterr().out
    record = json.loads((tmp_path / "pop.json").read_text())
    assert record["files"] == paths and len(record["results"]) == 2
    assert {"C_s_mean", "C_s_spread", "C_s_intrinsic", "C_b_mean", "used"} <= set(record)
    assert record["C_s"] == [r["C_s"] for r in record["results"]]
    assert all(p + ":" in text for p in paths) and "population: 2 shapes" in text
    assert rc == (0 if all(r["converged"] for r in record["results"]) else 1)
    # Noise-free points fitted to the relaxations' tolerance: the model fits
    # (fitting.MISFIT_FLOOR), though such residuals are smooth, so correlated.
    for r in record["results"]:
        assert r["loss"] < 1e-14 and r["misfit_correlation"] > 0.5 and r["model_fits"]
    assert record["used"] == [True, True]
    assert record["C_s_mean"] == pytest.approx(100.0, rel=1e-4)
    from adhesive_shell import fitting

    monkeypatch.setattr(fitting, "_fit_one", None)   # a rerun fits nothing
    assert cli.main(argv) == rc
    assert capsys.readouterr().out == text
    assert json.loads((tmp_path / "pop.json").read_text()) == record


def test_loss_landscape_is_lowest_at_the_true_constants_whatever_the_pose():
    """3 x 3 grid a factor 1.5 around the truth: the truth is the grid's
    minimum, its loss is at most the fixed-pose loss of the true shape
    (recomputed here with NumPy) and not below the noise, and moving the
    measured points (rotation about z, shift) leaves the landscape unchanged,
    since the pose is minimised over."""
    from adhesive_shell.fitting import loss_landscape

    mesh = a.icosphere(2, 0.75)
    cs, cb, noise = 100.0, 3.0, 1e-3
    # The landscape's own relaxation (plain L-BFGS, as the fit's).
    x, ok = equilibrium(a.Params.create(cs, cb), mesh, tol=1e-8, precondition="none")
    assert bool(ok)
    x = np.asarray(x)
    cloud = sample_cloud(x, np.asarray(mesh.faces), np.random.default_rng(3), m=300,
                         noise=noise, move=False)
    axes = (cs * 1.5 ** np.arange(-1, 2), cb * 1.5 ** np.arange(-1, 2))
    land = loss_landscape(cloud, mesh, *axes, pose=np.zeros(3), progress=False)
    assert land["loss"].shape == (3, 3) and land["converged"].all()
    assert np.unravel_index(np.argmin(land["loss"]), (3, 3)) == (1, 1)
    tri = x[np.asarray(mesh.faces)]
    nearest = np.argmin(((cloud[:, None] - tri.mean(1)[None]) ** 2).sum(-1), axis=1)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    dist = np.sum(normal[nearest] * (cloud - tri[nearest].mean(1)), axis=1)
    assert 0.5 * noise ** 2 < land["loss"][1, 1] <= np.mean(dist ** 2) * (1 + 1e-9)
    turn = 0.7
    rot = np.array([[np.cos(turn), -np.sin(turn), 0], [np.sin(turn), np.cos(turn), 0], [0, 0, 1]])
    shift = np.array([0.3, -0.2, 0.0])
    moved = cloud @ rot.T + shift
    back = np.array([-turn, *(-(rot.T @ shift)[:2])])  # the pose that undoes the move
    land_moved = loss_landscape(moved, mesh, *axes, pose=back + [0.03, 0.02, -0.02],
                                progress=False)
    # At the truth the pose minimum is sharp; away from it, nearest triangles
    # switch along the pose search and Gauss-Newton from two starts ends
    # within about 1% (measured: 0.9% at most on this grid).
    np.testing.assert_allclose(land_moved["loss"][1, 1], land["loss"][1, 1], rtol=1e-3)
    np.testing.assert_allclose(land_moved["loss"], land["loss"], rtol=2e-2)
    with pytest.raises(ValueError, match="pose"):
        loss_landscape(cloud, mesh, [cs], [cb], pose=[0.0, 1.0])
    with pytest.raises(ValueError, match="optimise_pose=False needs the pose"):
        loss_landscape(cloud, mesh, [cs], [cb], optimise_pose=False)


def test_misfit_correlation_is_zero_for_noise_and_near_one_for_a_smooth_misfit():
    """Neighbouring residuals: independent noise gives about 0 (spread
    1/sqrt(M)), a misfit smooth over the surface gives near 1."""
    from adhesive_shell.fitting import misfit_correlation

    rng = np.random.default_rng(0)
    pts = rng.normal(size=(2000, 3))
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    noise = misfit_correlation(pts, rng.normal(size=len(pts)))
    assert abs(noise) < 4 / np.sqrt(len(pts)), noise
    smooth = misfit_correlation(pts, pts[:, 2] + 0.5 * pts[:, 0])
    assert smooth > 0.9, smooth
    assert misfit_correlation(pts, np.zeros(len(pts))) == 0.0


def test_fit_many_fits_each_shape_and_measures_the_population(mesh, tmp_path, monkeypatch):
    """Two discs at C_s = 90 and 110 (C_b = 4), measured with fresh noise:
    the population's C_s spread is the truths' (14.1) and its C_b spread is
    within the error bars (intrinsic spread near 0). One worker (the
    processes' pool is tests/test_parallel.py's; a fit in a worker is the
    same computation). With ``out_dir`` a rerun loads each shape's stored fit
    instead of fitting again (the same record, inf errors included), and a
    stored fit of other options is not taken for this one."""
    from adhesive_shell import fitting
    from adhesive_shell.fitting import fit_many
    from adhesive_shell.paper import json_safe

    clouds = []
    for k, cs in enumerate((90.0, 110.0)):
        x, ok = equilibrium(a.Params.create(cs, 4.0), mesh, tol=1e-9, precondition="none")
        assert bool(ok)
        clouds.append(_measured(np.asarray(x), np.asarray(mesh.faces), np.random.default_rng(k)))
    options = dict(starts=[(120.0, 3.3)], profile=False)
    pop = fit_many(clouds, mesh, workers=1, progress=False, out_dir=tmp_path, **options)
    assert len(list((tmp_path / "fits").glob("*.npz"))) == 2
    fitted = []
    monkeypatch.setattr(fitting, "_fit_one", lambda *task: fitted.append(task) or pop.results[0])
    again = fit_many(clouds, mesh, workers=1, progress=False, out_dir=tmp_path, **options)
    assert not fitted       # both loaded
    assert json_safe(again.as_dict()) == json_safe(pop.as_dict())
    for mine, stored in zip(pop.results, again.results):
        assert np.array_equal(mine.positions, stored.positions)
        assert np.array_equal(mine.cov_log, stored.cov_log) and mine.C_s_std == stored.C_s_std
    fit_many(clouds[:1], mesh, workers=1, progress=False, out_dir=tmp_path,
             **dict(options, max_iterations=3))
    assert len(fitted) == 1  # other options: fitted, not loaded
    cut = tmp_path / "fits" / f"{fitting._shape_key(clouds[1], mesh, options)}.npz"
    cut.write_bytes(b"PK\x03\x04 cut short")      # an unreadable stored fit is refitted
    fit_many(clouds, mesh, workers=1, progress=False, out_dir=tmp_path, **options)
    assert len(fitted) == 2
    monkeypatch.undo()
    assert pop.used.all()
    assert np.allclose(pop.C_s, [90.0, 110.0], rtol=0.03)
    assert pop.C_s_mean == pytest.approx(100.0, rel=0.02)
    assert pop.C_s_spread == pytest.approx(np.sqrt(200.0), rel=0.15)
    assert pop.C_s_intrinsic == pytest.approx(np.sqrt(200.0), rel=0.15)
    assert pop.C_b_intrinsic < 0.1 * 4.0
    record = json.loads(json.dumps(json_safe(pop.as_dict())))
    assert len(record["results"]) == 2 and record["used"] == [True, True]
    with pytest.raises(ValueError, match="at least one target"):
        fit_many([], mesh)
    with pytest.raises(ValueError, match="target 1: .*shape"):
        fit_many([clouds[0], np.ones((4, 2))], mesh)


def test_starts_in_worker_processes_give_the_one_worker_result():
    """fit(workers=2) runs the starts, and then the four sides of the
    profile, in two processes (a spawned one and this one): the same result
    as one process, to the bit (icosphere(4), two starts)."""
    small = a.icosphere(4, 0.75)
    x, ok = equilibrium(a.Params.create(100.0, 4.0), small, tol=1e-9, precondition="none")
    assert bool(ok)
    cloud = _measured(np.asarray(x), np.asarray(small.faces), np.random.default_rng(1))
    options = dict(starts=[(130.0, 3.3), (80.0, 5.0)], progress=False)
    one = a.fit(cloud, small, workers=1, **options)
    two = a.fit(cloud, small, workers=2, **options)
    assert one.converged and two.converged and one.C_s_identified
    assert (two.C_s_interval, two.C_b_interval) == (one.C_s_interval, one.C_b_interval)
    assert two.profile == one.profile
    assert (two.C_s, two.C_b, two.loss) == (one.C_s, one.C_b, one.loss)
    assert (two.C_s_std, two.C_b_std) == (one.C_s_std, one.C_b_std)
    assert [s["loss"] for s in two.starts] == [s["loss"] for s in one.starts]
    np.testing.assert_array_equal(two.positions, one.positions)
    with pytest.raises(ValueError, match="workers"):
        a.fit(cloud, small, workers=0)


def test_levenberg_marquardt_goes_on_from_where_it_stopped_as_if_it_had_not():
    """A run stopped at its iteration limit and continued from (q, aux,
    residuals, lam) is the uninterrupted run, iterate for iterate (the race
    of fit relies on it): exponential decay fitted by its two constants."""
    from adhesive_shell.optim import Status, levenberg_marquardt

    t = np.linspace(0, 3, 40)
    data = 2.5 * np.exp(-1.3 * t) + 0.01 * np.random.default_rng(0).standard_normal(t.size)

    def res(q):
        return q[0] * np.exp(-q[1] * t) - data

    def fn(y, args):
        return (res(y[0]), None), 0

    def jac(y, args):
        q = y[0]
        e = np.exp(-q[1] * t)
        return np.stack([e, -q[0] * t * e], axis=1)

    q0 = np.array([0.5, 4.0])
    whole = levenberg_marquardt(fn, jac, q0, None, res(q0), max_iterations=12, rtol=0)
    part = levenberg_marquardt(fn, jac, q0, None, res(q0), max_iterations=3, rtol=0)
    assert part.status == int(Status.MAX_ITERATIONS) and part.iterations == 3
    rest = levenberg_marquardt(fn, jac, part.q, None, part.residuals, max_iterations=9, rtol=0,
                               lam0=part.lam)
    assert part.history + rest.history[1:] == whole.history
    np.testing.assert_array_equal(rest.q, whole.q)
    assert rest.lam == whole.lam and rest.status == whole.status
    # Restarted at the default damping instead, the iterates differ.
    fresh = levenberg_marquardt(fn, jac, part.q, None, part.residuals, max_iterations=9, rtol=0)
    assert part.history + fresh.history[1:] != whole.history


def test_the_race_stops_a_start_far_behind_and_changes_nothing_else():
    """fit's race (the default): a start with over RACE_FACTOR times the loss
    of a start that converged on a fit of the data after a round
    (RACE_ROUNDS) stops there (retired, and says why); the starts that go on
    are the runs without the race, to the bit, and the result is the one of
    every start run to its end, to within STD_TOL standard errors: run to its
    end, the far start reaches the same minimum, its pose searched again at
    its end (POSE_SEARCHES), and stops a little elsewhere in its tolerance
    (icosphere(4), a disc (100, 4))."""
    from adhesive_shell import fitting

    small = a.icosphere(4, 0.75)
    x, ok = equilibrium(a.Params.create(100.0, 4.0), small, tol=1e-9, precondition="none")
    assert bool(ok)
    cloud = _measured(np.asarray(x), np.asarray(small.faces), np.random.default_rng(1))
    options = dict(starts=[(130.0, 3.3), (1000.0, 1000.0)], progress=False, profile=False)
    raced = a.fit(cloud, small, **options)  # the default: the race
    every = a.fit(cloud, small, race=False, **options)  # every start to its end
    assert raced.converged and raced.model_fits
    for name in ("C_s", "C_b"):
        assert (abs(getattr(raced, name) - getattr(every, name))
                <= fitting.STD_TOL * getattr(raced, f"{name}_std")), name
    assert abs(raced.loss - every.loss) < 1e-2 * raced.loss
    good, far = raced.starts
    assert not good["retired"] and good == every.starts[0]
    assert far["retired"] and not far["converged"] and "stopped after" in far["message"]
    assert far["loss"] > fitting.RACE_FACTOR * raced.loss and "converged at" in far["message"]
    assert far["iterations"] in fitting.RACE_ROUNDS and good["converged"]
    assert good["iterations"] <= far["iterations"]  # it had converged by that round
    assert not any(s["retired"] for s in every.starts) and every.starts[1]["converged"]
    # A given start converged on a fit: no default start was added.
    assert len(raced.starts) == 2 and not any(s["fallback"] for s in raced.starts)
    assert every.starts[1]["pose_searches"] >= 1
    # In two processes a start's next round may run before the decision on
    # the round it follows (and be dropped when that decision stops it): the
    # same result, every start's run to the bit.
    two = a.fit(cloud, small, workers=2, **options)
    assert two.starts == raced.starts
    assert (two.C_s, two.C_b, two.loss, two.C_s_std) == (raced.C_s, raced.C_b, raced.loss,
                                                         raced.C_s_std)
    with pytest.raises(ValueError, match="race must be True or False"):
        a.fit(cloud, small, race="yes")


def test_given_starts_without_a_converged_fit_fall_back_on_the_default_starts():
    """fit(starts=...): where none of the given starts converges on a fit of
    the data (here: one iteration each), the default starts not among them
    are fitted too, marked ``fallback``; ``fallback=False`` keeps to the given
    starts (icosphere(4), a disc (100, 4), no hops)."""
    from adhesive_shell.paper import FIGURE2_POINTS

    small = a.icosphere(4, 0.75)
    x, ok = equilibrium(a.Params.create(100.0, 4.0), small, tol=1e-9, precondition="none")
    cloud = _measured(np.asarray(x), np.asarray(small.faces), np.random.default_rng(1))
    given = [(130.0, 3.3), (150.0, 9.0)]  # the second is a default start
    options = dict(starts=given, progress=False, profile=False, hops=0, max_iterations=1)
    r = a.fit(cloud, small, **options)
    assert not r.converged
    starts = [(s["start_C_s"], s["start_C_b"]) for s in r.starts]
    defaults = [(p[1], p[2]) for p in FIGURE2_POINTS]
    assert starts[:2] == given and not any(s["fallback"] for s in r.starts[:2])
    assert starts[2:] == [d for d in defaults if d != (150.0, 9.0)]
    assert all(s["fallback"] for s in r.starts[2:])
    alone = a.fit(cloud, small, fallback=False, **options)
    assert [(s["start_C_s"], s["start_C_b"]) for s in alone.starts] == given
    assert alone.starts == r.starts[:2]
    with pytest.raises(ValueError, match="fallback must be True or False"):
        a.fit(cloud, small, fallback=1)


def test_a_profile_that_meets_a_lower_loss_goes_on_from_there():
    """A fit whose best run is no minimum (here stopped after one iteration):
    its profile meets a loss lower by more than the profile's threshold, so
    the fit goes on from that point (PROFILE_RESTARTS; listed in ``starts``
    with ``profile`` True) and reports that run, whose loss is below the
    start's; without the profile the start's run is the result
    (icosphere(4), a disc (100, 4); the given start alone, fallback=False)."""
    small = a.icosphere(4, 0.75)
    x, ok = equilibrium(a.Params.create(100.0, 4.0), small, tol=1e-9, precondition="none")
    cloud = _measured(np.asarray(x), np.asarray(small.faces), np.random.default_rng(1))
    options = dict(starts=[(130.0, 3.3)], max_iterations=1, progress=False, fallback=False)
    plain = a.fit(cloud, small, profile=False, **options)
    r = a.fit(cloud, small, **options)
    first, *later = r.starts
    assert not first["profile"] and later and all(s["profile"] for s in later)
    assert first["loss"] == plain.loss and first["C_s"] == plain.C_s
    assert r.loss == min(s["loss"] for s in r.starts) < first["loss"] - r.profile["delta_loss"]
    assert r.loss == later[-1]["loss"] and (r.C_s, r.C_b) == (later[-1]["C_s"], later[-1]["C_b"])
    # The run from the profile started where the profile met the lower loss,
    # not where the start ended.
    assert (later[0]["start_C_s"], later[0]["start_C_b"]) != (first["C_s"], first["C_b"])
    # One iteration: the iteration limit, said so; intervals about a point
    # that is no minimum are no confidence intervals, so nothing is identified.
    assert not r.converged and "not converged" in r.message
    assert not (r.C_s_identified or r.C_b_identified) and np.isinf(r.C_s_std)


def test_a_profile_step_that_jumps_is_halved():
    """_profile_side on a made-up loss (each refit answers at once): where
    the loss is the quadratic the Gauss-Newton half-width gn predicts, the
    crossing is found from the first step, exactly; where it jumps to 100
    times the threshold beyond 0.07 (a refit that followed another state),
    the step is halved (PROFILE_BISECTIONS times) and the bound put at the
    end of the last step, past the jump and within the last bracket, where
    interpolating the one far step would have put it at 0.001."""
    import types

    from adhesive_shell import fitting

    q0 = np.array([np.log(100.0), np.log(2.0)])
    best = dict(q=q0, loss=1.0, x=None, corr=None)
    threshold, gn = 0.01, 0.1

    def side(jump):
        def refit(q, k, aux, *args):
            t = abs(q[k] - q0[k])
            loss = 1.0 + (100 * threshold if t > jump else threshold * (t / gn) ** 2)
            return q, aux, loss

        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(fitting, "_refit", refit)
            return fitting._profile_side(1, -1.0, best, types.SimpleNamespace(), None, None, None,
                                         threshold, 0.1, 8, 1e-6, gn)

    d, points, lowest, failed = side(np.inf)
    assert d == pytest.approx(gn) and len(points) == 1 and lowest is None and failed is None
    d, points, lowest, failed = side(0.07)
    assert len(points) == 1 + fitting.PROFILE_BISECTIONS
    assert 0.07 < d <= 0.07 + 0.1 / 2 ** fitting.PROFILE_BISECTIONS


#: Made-up starts of the race, (cost per iteration, loss): iterations to converge.
_MADE_UP = {(10.0, 1e-3): 2, (1.0, 1.0): 30, (1.0, 2e-3): 1, (1.0, 3.0): 30}


def _made_up_round(run, start, limit):
    """A round of a made-up start of the race (_MADE_UP): its loss falls a
    little each iteration, its steps never clipped, its model fitting the
    data; ``cost``: the round's iterations times the start's cost."""
    cost, loss = start
    converge = _MADE_UP[start]
    done = 0 if run is None else run["iterations"]
    it = min(done + limit, converge)
    status = Status.CONVERGED if it >= converge else Status.MAX_ITERATIONS
    return dict(q=[float(np.log(cost)), float(np.log(loss))], loss=loss * (1 + 1 / (1 + it)),
                iterations=it, status=int(status), clipped=[False] * it,
                model_fits=(0.0, True, 0.3), cost=cost * (it - done))


def test_the_race_runs_ahead_of_its_decision_in_pieces_and_not_for_a_certain_loser():
    """With two workers, a start's round computed ahead of the decision on
    the round before runs in pieces of RACE_PIECE iterations (1 here): when
    the decision stops the start, the race waits for at most one piece, not
    for the rest of its run. And a start that the decision will stop
    whatever the slower starts report (it loses against a start that has
    converged already) runs nothing ahead. Either way the runs are those of
    one worker, round after round. On a made-up clock (run_dynamic simulated
    for two workers; each task's cost its iterations times its start's):
    the start of cost 10 converges on a fit at t = 20; the one 1000 times
    behind runs ahead until then (before the pieces, its last round of 20
    iterations ran on to t = 30); beside a start that converged at t = 1, it
    runs its first round alone."""
    import heapq
    import types

    from adhesive_shell import fitting

    problem = types.SimpleNamespace(measured=np.zeros((3, 3)))
    limits = list(fitting.RACE_ROUNDS) + [30]

    def race(starts, run_dynamic):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(fitting.parallel, "run_dynamic", run_dynamic)
            mp.setattr(fitting, "RACE_PIECE", 1)
            return fitting._race(starts, limits, problem, 2, lambda *a: None, 30,
                                 lambda run, start, limit: (run, start, limit),
                                 task=_made_up_round)

    def two_workers(fn, schedule, workers, on_done):
        now, running, order = 0.0, [], 0
        clock["cost"] = {}
        while True:
            while len(running) < workers and (task := schedule()) is not None:
                out = fn(*task[1])
                k = task[0][0]
                clock["cost"][k] = clock["cost"].get(k, 0.0) + out["cost"]
                heapq.heappush(running, (now + out["cost"], order, task[0], out))
                order += 1
            if not running:
                break
            now, _, key, out = heapq.heappop(running)
            if key == (0, -1):
                clock["decision"] = now
            on_done(key, out)
        clock["end"] = now

    def one_worker(fn, schedule, workers, on_done):
        while (task := schedule()) is not None:
            on_done(task[0], fn(*task[1]))

    def lean(runs):
        return [{k: v for k, v in r.items() if k != "cost"} for r in runs]

    clock = {}
    slow, behind, quick, far = list(_MADE_UP)
    two = race([slow, behind], two_workers)
    assert lean(two) == lean(race([slow, behind], one_worker))
    assert two[0]["status"] == int(Status.CONVERGED)
    assert two[1]["retired"] and two[1]["iterations"] == fitting.RACE_ROUNDS[0]
    assert clock["decision"] == 20.0
    assert clock["end"] <= clock["decision"] + 1.0  # one piece: 1 iteration
    three = race([quick, far, slow], two_workers)
    assert lean(three) == lean(race([quick, far, slow], one_worker))
    assert three[1]["retired"] and three[1]["iterations"] == fitting.RACE_ROUNDS[0]
    assert clock["cost"][1] == fitting.RACE_ROUNDS[0]  # its first round, nothing more


def test_the_race_waits_for_a_converged_fit_and_spares_travelling_starts():
    """_race_losers on made-up runs: nothing stops before a start has
    converged on a state whose model fits the data (a fit still on its way,
    or a converged misfit, is no reference); then the unfinished starts over
    RACE_FACTOR times its loss stop, except one whose last step was clipped
    at the step limit (still travelling) while it is within
    RACE_TRAVEL_FACTOR, and those within the factor go on."""
    import types

    from adhesive_shell import fitting
    from adhesive_shell.optim import Status

    problem = types.SimpleNamespace(measured=np.zeros((3, 3)))
    done, going = int(Status.CONVERGED), int(Status.MAX_ITERATIONS)

    def run(loss, status, fits=True, last_clipped=False, iterations=4):
        return dict(loss=loss, status=status, iterations=iterations,
                    clipped=[True] * (iterations - 1) + [last_clipped],
                    model_fits=(0.0, fits, 0.3))

    # Clipped in every step but the last: no longer travelling.
    far, travelling, near = run(1.0, going), run(1.0, going, last_clipped=True), run(5e-3, going)
    # The lowest loss is a start still iterating: no reference yet.
    assert fitting._race_losers([run(1e-4, going), far, near], problem, 30) == ([], [0, 1, 2],
                                                                                None)
    # A converged start whose model misses the data is no reference either.
    assert fitting._race_losers([run(1e-3, done, fits=False), far], problem, 30)[0] == []
    losers, go_on, best = fitting._race_losers([run(1e-3, done), far, travelling, near],
                                               problem, 30)
    assert (losers, go_on, best) == ([1], [2, 3], 1e-3)
    # Travelling, but farther behind than RACE_TRAVEL_FACTOR: it stops too.
    far_off = run(1e-3 * fitting.RACE_TRAVEL_FACTOR * 1.5, going, last_clipped=True)
    assert fitting.RACE_TRAVEL_FACTOR > fitting.RACE_FACTOR
    assert fitting._race_losers([run(1e-3, done), far_off, travelling], problem, 30)[:2] == (
        [1], [2])
    # A start at its iteration limit is not "unfinished".
    assert fitting._race_losers([run(1e-3, done), run(1.0, going, iterations=30)],
                                problem, 30)[:2] == ([], [])


def test_levenberg_marquardt_stops_once_a_step_is_within_the_error_bars():
    """levenberg_marquardt(std_tol=): on a straight line through noisy points
    (linear: one Gauss-Newton step reaches the optimum) it stops at the
    second Jacobian, before any trial there, with the least-squares answer;
    marginal_covariance gives the textbook variance of the slope; without
    std_tol the same run goes on until the loss stops changing."""
    from adhesive_shell.optim import levenberg_marquardt, marginal_covariance

    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 1.0, 50)
    y = 2.0 * t + 0.5 + 0.01 * rng.standard_normal(t.size)
    A = np.stack([t, np.ones_like(t)], axis=1)
    calls = []

    def fn(yq, args):
        q, _ = yq
        calls.append(q.copy())
        return (A @ q - y, None), 0

    out = levenberg_marquardt(fn, lambda yq, args: A, np.zeros(2), None, -y, std_tol=0.01,
                              lam0=1e-12)
    exact = np.linalg.lstsq(A, y, rcond=None)[0]
    assert out.converged and out.iterations == 2 and len(calls) == 1
    assert "standard errors" in out.message
    assert out.jacobian is A  # evaluated at the returned q, so handed back
    np.testing.assert_allclose(out.q, exact, rtol=1e-9)
    s2 = out.loss / (t.size - 2)
    var_slope = s2 / np.sum((t - t.mean()) ** 2)
    np.testing.assert_allclose(marginal_covariance(A, 1, s2)[0, 0], var_slope, rtol=1e-10)
    # A zero mode among the other parameters (a duplicated column) leaves the
    # first one's variance defined; a singular first block gives None.
    np.testing.assert_allclose(marginal_covariance(np.column_stack([A, A[:, 1]]), 1, s2)[0, 0],
                               var_slope, rtol=1e-8)
    assert marginal_covariance(np.column_stack([A[:, :1], A[:, :1]]), 2, s2) is None
    calls.clear()
    plain = levenberg_marquardt(fn, lambda yq, args: A, np.zeros(2), None, -y, lam0=1e-12)
    assert plain.converged and len(calls) > 1 and "stopped changing" in plain.message
    assert plain.jacobian is None  # its last Jacobian was before the accepted step


def test_no_fresh_relaxation_once_the_model_fits_the_data(monkeypatch):
    """Each trial step relaxes from the accepted shape and, only while the
    accepted state misses the data, also from the seeded fresh start: a fit
    started at the truth (it fits from the start) relaxes from the fresh
    start once, for the start itself; one started far off does so again."""
    from adhesive_shell import fitting

    small = a.icosphere(4, 0.75)
    x, ok = equilibrium(a.Params.create(100.0, 4.0), small, tol=1e-9, precondition="none")
    cloud = _measured(np.asarray(x), np.asarray(small.faces), np.random.default_rng(1))
    fresh = []
    original = fitting.equilibrium

    def counting(*args, x0=None, **kw):
        fresh.append(x0 is None)
        return original(*args, x0=x0, **kw)

    monkeypatch.setattr(fitting, "equilibrium", counting)
    near = a.fit(cloud, small, starts=[(100.0, 4.0)], progress=False, profile=False, hops=0)
    # The start's own relaxation is fresh; every trial after it (at least one) is warm.
    assert near.model_fits and sum(fresh) == 1 and fresh[0] and len(fresh) >= 2
    fresh.clear()
    far = a.fit(cloud, small, starts=[(300.0, 1.5)], progress=False, profile=False, hops=0,
                max_iterations=3)
    assert sum(fresh) > 1, far.starts


def test_a_profile_side_that_fails_is_open_and_says_where(monkeypatch):
    """Where a refit along the profile fails (a relaxation or Hessian solve),
    that side is open, the record says at which value (C_b_failed), and the
    message says why; the side that did not fail is bounded as before."""
    from adhesive_shell import fitting

    small = a.icosphere(4, 0.75)
    x, ok = equilibrium(a.Params.create(100.0, 4.0), small, tol=1e-9, precondition="none")
    cloud = _measured(np.asarray(x), np.asarray(small.faces), np.random.default_rng(1))
    options = dict(starts=[(100.0, 4.0)], progress=False, hops=0)
    good = a.fit(cloud, small, **options)
    assert good.profile["C_b_failed"] == {"low": None, "high": None}
    assert 0 < good.C_b_interval[0] and np.isfinite(good.C_b_interval[1])
    original = fitting._refit

    def failing(q, k, *args, **kw):  # every refit below the fitted C_b fails
        return None if k == 1 and q[1] < np.log(good.C_b) else original(q, k, *args, **kw)

    monkeypatch.setattr(fitting, "_refit", failing)
    bad = a.fit(cloud, small, **options)
    at = bad.profile["C_b_failed"]["low"]
    assert at is not None and at < good.C_b and bad.profile["C_b_failed"]["high"] is None
    assert bad.C_b_interval[0] == 0.0 and bad.C_b_interval[1] == pytest.approx(good.C_b_interval[1])
    assert not bad.C_b_identified and np.isinf(bad.C_b_std)
    assert f"the profile of C_b stopped at {at:.3g}" in bad.message and "low side is open" in bad.message
    assert bad.C_s_interval == pytest.approx(good.C_s_interval)


def test_the_same_relaxation_asked_for_again_is_answered_from_memory(monkeypatch):
    """A fit relaxes each (constants, start shape) once: a fresh relaxation
    is kept by its constants, a warm one while it starts from the same shape
    (a step clipped in both constants repeats them for every damping tried).
    What memory answers is what the relaxation gives again, to the bit, and
    a fit started far off asks for no relaxation twice, and relaxes its start
    at the start's constants exactly."""
    from adhesive_shell import fitting
    from adhesive_shell.energy import PAPER_SCENE

    small = a.icosphere(4, 0.75)
    x, ok = equilibrium(a.Params.create(100.0, 4.0), small, tol=1e-9, precondition="none")
    cloud = _measured(np.asarray(x), np.asarray(small.faces), np.random.default_rng(1))
    calls = []
    original = fitting.equilibrium

    def counting(params, mesh, *, x0=None, **kw):
        calls.append((float(params.C_s), float(params.C_b),
                      None if x0 is None else np.asarray(x0).tobytes(), kw["precondition"]))
        return original(params, mesh, x0=x0, **kw)

    monkeypatch.setattr(fitting, "equilibrium", counting)
    ctx = fitting._setup("cloud", cloud, small, 1.0, 1.0, PAPER_SCENE, 1e-8, 0, 0)
    theta = np.log([100.0, 4.0])
    (x1, ok1), = ctx.relax_at(theta, None, None)
    assert len(calls) == 1 and ok1
    assert ctx.relax_at(theta.copy(), None, None)[0][0] is x1 and len(calls) == 1
    near = theta + [0.1, -0.1]
    warm, fresh = ctx.relax_at(near, x1, None)
    assert len(calls) == 3  # from x1, and fresh at the new constants
    again = ctx.relax_at(near.copy(), x1, None)
    assert again[0][0] is warm[0] and again[1][0] is fresh[0] and len(calls) == 3
    # From another shape (the same values, another array): warm again, fresh from memory.
    other = ctx.relax_at(near, np.array(x1), None)
    assert len(calls) == 4 and other[1][0] is fresh[0]
    # The kept results are what the relaxations give when run again.
    p = ctx.params_at(near)
    redo_warm = original(p, small, x0=x1, tol=1e-8, seed=0, precondition="laplacian")[0]
    redo_fresh = original(p, small, tol=1e-8, seed=0, precondition="none")[0]
    assert np.array_equal(np.asarray(redo_warm), np.asarray(warm[0]))
    assert np.array_equal(np.asarray(redo_fresh), np.asarray(fresh[0]))
    # A start far off, whose steps clip in both constants: relaxations asked
    # for again (before, 19 relaxations of 13 kinds), each run once.
    calls.clear()
    asked = []
    setup = fitting._setup

    def asking(*args):
        ctx = setup(*args)
        relax_at = ctx.relax_at

        def relax_at_asked(theta, x_prev, pose, fresh=True, release=False, constants=None):
            asked.append(1 if x_prev is None or not fresh else 2)
            return relax_at(theta, x_prev, pose, fresh, release, constants)

        ctx.relax_at = relax_at_asked
        return ctx

    monkeypatch.setattr(fitting, "_setup", asking)
    a.fit(cloud, small, starts=[(3000.0, 0.05)], progress=False, profile=False, hops=0,
          max_iterations=4)
    assert len(calls) == len(set(calls)) and sum(asked) > len(calls) > 4
    # The start is relaxed at its constants as given, not at exp(log(C)), which
    # for 3000 and 0.05 differs in the last digit.
    assert calls[0][:2] == (3000.0, 0.05) and np.exp(np.log(3000.0)) != 3000.0
