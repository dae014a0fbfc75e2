"""Phase-diagram protocols on a small mesh: layout, continuation, flags, bad input."""

import jax
import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell.sweep import phase_diagram, phase_diagrams, parse_values

CS = [100.0, 300.0]
CB = [9.0, 2.0, 5.0]  # deliberately unsorted: results follow the given order


@pytest.fixture(scope="module")
def tiny():
    return a.icosphere(3, 0.75)


@pytest.fixture(scope="module")
def diagrams(tiny):
    return {p: phase_diagram(CS, CB, p, mesh=tiny, keep_positions=True)
            for p in ("fresh", "down", "up")}


def test_layout_follows_the_given_axes(diagrams):
    for pd in diagrams.values():
        np.testing.assert_array_equal(pd.C_s, CS)
        np.testing.assert_array_equal(pd.C_b, CB)
        for name in ("E_s", "E_b", "W", "E_tot", "Delta", "H_over_R", "converged",
                     "iterations", "max_grad", "shape_class", "ridges"):
            assert pd[name].shape == (2, 3), name
        assert pd.positions.shape == (2, 3, 92, 3)
        assert pd["converged"].all()


def test_grid_point_equals_single_relaxation(diagrams, tiny):
    pd = diagrams["fresh"]
    r = a.relax(a.Params.create(CS[1], CB[2]), tiny)
    np.testing.assert_allclose(pd["E_tot"][1, 2], float(r.E_tot), rtol=1e-10)
    np.testing.assert_allclose(pd["Delta"][1, 2], float(a.observables.asphericity(r.positions)), atol=1e-8)


def test_fresh_batched_equals_looped(diagrams, tiny):
    # On a CPU "fresh" defaults to one call per point; the vmapped call
    # (the default on accelerators) reaches the same minima.
    looped = phase_diagram(CS, CB, "fresh", mesh=tiny, batched=False)
    batched = phase_diagram(CS, CB, "fresh", mesh=tiny, batched=True)
    np.testing.assert_allclose(batched["E_tot"], looped["E_tot"], rtol=1e-10)
    np.testing.assert_array_equal(batched["shape_class"], looped["shape_class"])
    assert looped["converged"].all() and batched["converged"].all()
    default = diagrams["fresh"]["E_tot"]
    expected = looped if jax.default_backend() == "cpu" else batched
    np.testing.assert_array_equal(default, expected["E_tot"])


def test_continuation_starts_where_it_says(diagrams):
    fresh, down, up = diagrams["fresh"], diagrams["down"], diagrams["up"]
    # "down" starts at the largest C_b (9, index 0) from the same perturbed sphere.
    np.testing.assert_allclose(down["E_tot"][:, 0], fresh["E_tot"][:, 0], rtol=1e-10)
    # "up" is continued from the "down" minimum and from the fresh one at the
    # smallest C_b (2, index 1), the lower taken; there both are relaxed
    # already, so that step takes no iteration.
    lower = np.minimum(down["E_tot"][:, 1], fresh["E_tot"][:, 1])
    np.testing.assert_allclose(up["E_tot"][:, 1], lower, rtol=1e-12)
    expected = np.where(fresh["E_tot"][:, 1] < down["E_tot"][:, 1], "fresh", "down")
    distinct = np.abs(fresh["E_tot"][:, 1] - down["E_tot"][:, 1]) > 1e-8 * np.abs(lower)
    assert up["start"].shape == (2, 3)
    np.testing.assert_array_equal(up["start"][:, 1][distinct], expected[distinct])
    assert (up["iterations"][:, 1] == 0).all()
    # Every continued point is a minimum of its own (C_s, C_b): E_tot recomputed.
    for pd in (down, up):
        for i, cs in enumerate(CS):
            for j, cb in enumerate(CB):
                e = a.PAPER_SCENE.energy(pd.positions[i, j], a.Params.create(cs, cb),
                                         a.icosphere(3, 0.75))
                np.testing.assert_allclose(float(e), pd["E_tot"][i, j], rtol=1e-12)


def test_unconverged_points_are_flagged(tiny):
    pd = phase_diagram([150.0], [1.0, 9.0], "down", mesh=tiny, max_iterations=3)
    assert not pd["converged"].any()
    assert (pd["iterations"] == 3).all()


@pytest.mark.parametrize("text, expected", [("1:3:0.5", [1, 1.5, 2, 2.5, 3]),
                                            ("100,300,500", [100, 300, 500]),
                                            ("1:12:0.5", np.arange(1, 12.01, 0.5))])
def test_parse_values(text, expected):
    np.testing.assert_allclose(parse_values(text, "cb"), expected)


@pytest.mark.parametrize("text", ["1:3", "3:1:0.5", "1:3:0", "a,b", "", "1:3:-1"])
def test_parse_values_rejects(text):
    with pytest.raises(ValueError, match="cb"):
        parse_values(text, "cb")


@pytest.mark.parametrize("kwargs, match", [(dict(protocol="sideways"), "protocol"),
                                           (dict(cs_values=[-1.0]), "C_s"),
                                           (dict(cb_values=[np.nan]), "C_b"),
                                           (dict(eps=-1.0), "eps")])
def test_bad_input(tiny, kwargs, match):
    args = dict(cs_values=[100.0], cb_values=[2.0], protocol="fresh", mesh=tiny)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        phase_diagram(**args)


_KILL_AFTER_FIRST_CHUNK = """
import os, signal, sys
import jax
jax.config.update("jax_enable_x64", True)
import adhesive_shell as a
from adhesive_shell.sweep import phase_diagram

def progress(done, total, message):
    if done == 1:
        os.kill(os.getpid(), signal.SIGKILL)

phase_diagram([100.0, 200.0, 300.0], [2.0, 6.0], "down", mesh=a.icosphere(2, 0.75),
              out_dir=sys.argv[1], progress=progress)
"""


def test_killed_sweep_resumes_and_loses_only_the_chunk_in_flight(tmp_path):
    import os
    import subprocess
    import sys

    out = tmp_path / "sweep"
    env = dict(os.environ, PYTHONPATH=os.path.dirname(os.path.dirname(__file__)))
    proc = subprocess.run([sys.executable, "-c", _KILL_AFTER_FIRST_CHUNK, str(out)], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == -9, proc.stderr  # SIGKILL, after chunk 1 was written
    saved = sorted((out / "chunks").glob("*.npz"))
    assert len(saved) == 1
    messages = []
    mesh = a.icosphere(2, 0.75)
    resumed = phase_diagram([100.0, 200.0, 300.0], [2.0, 6.0], "down", mesh=mesh, out_dir=out,
                            progress=lambda d, t, m: messages.append(m))
    assert "loaded" in messages[0] and all("loaded" not in m for m in messages[1:])
    assert len(sorted((out / "chunks").glob("*.npz"))) == 3
    fresh = phase_diagram([100.0, 200.0, 300.0], [2.0, 6.0], "down", mesh=mesh)
    for name in ("E_tot", "H_over_R", "Delta", "converged"):
        np.testing.assert_array_equal(resumed[name], fresh[name])
    # Other arguments never pick up these chunks.
    messages.clear()
    phase_diagram([100.0, 200.0, 300.0], [2.0, 6.0], "down", mesh=mesh, out_dir=out, seed=1,
                  progress=lambda d, t, m: messages.append(m))
    assert all("loaded" not in m for m in messages)


def test_cli_phase_diagram_writes_grid(tmp_path):
    from adhesive_shell import cli

    out = tmp_path / "pd"
    rc = cli.main(["phase-diagram", "--cs", "100,300", "--cb", "2:6:2", "--nu", "2",
                   "--protocol", "fresh", "--out", str(out)])
    with np.load(out / "phase.npz") as d:
        np.testing.assert_array_equal(d["C_s"], [100.0, 300.0])
        np.testing.assert_array_equal(d["C_b"], [2.0, 4.0, 6.0])
        for name in ("E_s", "E_b", "W", "E_tot", "Delta", "H_over_R", "converged"):
            assert d[name].shape == (2, 3)
        assert d["converged"].all() and rc == 0
        assert str(d["protocol"]) == "fresh"
    for name in ("phase.png", "phase_H_over_R.png"):
        assert (out / name).stat().st_size > 0, name


_FOUR_DEVICES = """
import json, os, sys
os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import adhesive_shell as a
from adhesive_shell import sweep
assert len(jax.devices()) == 4
placed = sweep._shard_batch(jnp.zeros((6, 3)), 6)
assert placed.shape == (8, 3) and len(placed.sharding.device_set) == 4
runs = sweep.phase_diagrams([100.0, 200.0, 300.0], [2.0, 6.0], ("fresh", "down", "up"),
                            mesh=a.icosphere(3, 0.75))
out = {p: {k: pd[k].tolist() for k in ("E_tot", "H_over_R", "converged")}
       for p, pd in runs.items()}
print(json.dumps(out))
"""


def test_four_devices_shard_the_grid_and_agree_with_one(tiny):
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=os.path.dirname(os.path.dirname(__file__)))
    proc = subprocess.run([sys.executable, "-c", _FOUR_DEVICES], env=env, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    sharded = json.loads(proc.stdout.strip().splitlines()[-1])
    # One device; the protocols computed together equal separate runs
    # (test_joint_protocols_equal_separate_runs).
    ones = phase_diagrams([100.0, 200.0, 300.0], [2.0, 6.0], ("fresh", "down", "up"), mesh=tiny)
    assert set(sharded) == {"fresh", "down", "up"}
    for protocol, values in sharded.items():
        single = ones[protocol]
        assert np.all(values["converged"]) and single["converged"].all()
        np.testing.assert_allclose(values["E_tot"], single["E_tot"], rtol=1e-10)
        np.testing.assert_allclose(values["H_over_R"], single["H_over_R"], atol=1e-7)


def test_joint_protocols_equal_separate_runs(diagrams, tiny):
    from adhesive_shell.sweep import phase_diagrams

    joint = phase_diagrams(CS, CB, ("up", "down", "fresh"), mesh=tiny)
    assert set(joint) == {"up", "down", "fresh"}
    for protocol, pd in joint.items():
        assert pd.protocol == protocol
        np.testing.assert_array_equal(pd["E_tot"], diagrams[protocol]["E_tot"])
        np.testing.assert_array_equal(pd["shape_class"], diagrams[protocol]["shape_class"])
