"""The command line: outputs, file format, help, exit statuses, clean errors."""

import json
import os
import stat
import subprocess
import sys

import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell import archive, cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _program(*argv, timeout=300, env=None):
    env = dict(os.environ if env is None else env, PYTHONPATH=ROOT)
    return subprocess.run([sys.executable, "-m", "adhesive_shell.cli", *argv],
                          capture_output=True, text=True, env=env, timeout=timeout)


@pytest.fixture(scope="module")
def relaxed(tmp_path_factory):
    """One `relax` run (nu = 3, N = 92) under umask 027, with --export."""
    out = tmp_path_factory.mktemp("relax") / "run"
    old = os.umask(0o027)
    try:
        proc = _program("relax", "--cs", "150", "--cb", "9", "--nu", "3", "--color", "E_b",
                        "--out", str(out), "--export", str(out / "shape.vtu"))
    finally:
        os.umask(old)
    return out, proc


def test_relax_writes_documented_files(relaxed):
    out, proc = relaxed
    assert proc.returncode == 0, proc.stderr  # converges (452 iterations, max|grad E| 8.5e-7)
    for name in ("shell.npz", "side.png", "bottom.png", "view3d.png", "observables.json",
                 "shape.vtu"):
        assert (out / name).stat().st_size > 0
    data = archive.load_shell(out / "shell.npz")
    required = ["positions", "rest_positions", "faces", "C_s", "C_b", "eps", "sigma", "E_s",
                "E_b", "W", "E_tot", "Delta", "H_over_R", "shape_class", "converged",
                "iterations", "max_grad"]
    assert not [k for k in required if k not in data]
    assert data["positions"].shape == (92, 3) and data["faces"].shape == (180, 3)
    assert data["C_s"] == 150.0 and data["C_b"] == 9.0 and data["nu"] == 3
    assert data["converged"] == (proc.returncode == 0)
    np.testing.assert_allclose(data["E_tot"], data["E_s"] + data["E_b"] + data["W"], rtol=1e-12)
    assert data["shape_class"] == "a"  # C_s = 150, C_b = 9 at nu = 3: a sphere (H = 0.11 L0)
    # the summary says "converged (reason)" once, not "converged: converged: ..."
    summary = proc.stdout.splitlines()[0]
    assert ("converged (max |grad E| <= tol)" in summary) == (proc.returncode == 0), summary
    assert "converged: converged" not in proc.stdout.lower()
    assert "not converged: not converged" not in proc.stdout.lower()


def test_outputs_share_the_umask_permissions(relaxed):
    out, _ = relaxed
    modes = {name: stat.S_IMODE((out / name).stat().st_mode)
             for name in ("shell.npz", "observables.json", "side.png", "shape.vtu")}
    assert modes["shell.npz"] == 0o640, {k: oct(v) for k, v in modes.items()}
    assert len(set(modes.values())) == 1, {k: oct(v) for k, v in modes.items()}
    assert not [p for p in os.listdir(out) if p.endswith(".tmp")]


def test_relax_export_holds_the_relaxed_shape(relaxed, tmp_path):
    meshio = pytest.importorskip("meshio")
    out, _ = relaxed
    data = archive.load_shell(out / "shell.npz")
    m = meshio.read(out / "shape.vtu")
    np.testing.assert_array_equal(m.points, data["positions"])
    np.testing.assert_array_equal(m.cells[0].data, data["faces"])
    # per-bead energies sum to the stored energies
    for k in ("E_s", "E_b", "W", "E_tot"):
        np.testing.assert_allclose(m.point_data[k].sum(), data[k], rtol=1e-9, atol=1e-12)
    # the export command gives the same file content from shell.npz
    assert cli.main(["export", str(out / "shell.npz"), str(tmp_path / "again.ply")]) == 0
    again = meshio.read(tmp_path / "again.ply")
    np.testing.assert_array_equal(again.points, data["positions"])
    np.testing.assert_allclose(again.point_data["E_b"], m.point_data["E_b"], rtol=1e-12)


def test_phase_diagram_export_writes_one_file_per_point(tmp_path, capsys):
    meshio = pytest.importorskip("meshio")
    out = tmp_path / "pd"
    rc = cli.main(["phase-diagram", "--cs", "100", "--cb", "3,6", "--nu", "2",
                   "--protocol", "fresh", "--out", str(out), "--export",
                   str(out / "vtk" / "s.vtu"), "--no-progress"])
    assert rc == 0  # both points converge
    diagram, meta = archive.load_phase(out / "phase.npz")
    assert diagram.positions.shape == (1, 2, 42, 3) and meta["nu"] == 2
    m = meshio.read(out / "vtk" / "s_Cs100_Cb6.vtu")
    np.testing.assert_array_equal(m.points, diagram.positions[0, 1])
    np.testing.assert_allclose(m.point_data["E_tot"].sum(), diagram["E_tot"][0, 1], rtol=1e-9)
    # and from the file, with the export command
    assert cli.main(["export", str(out / "phase.npz"), str(tmp_path / "o" / "p.obj")]) == 0
    assert sorted(os.listdir(tmp_path / "o")) == ["p_Cs100_Cb3.obj", "p_Cs100_Cb6.obj"]


def test_version_and_help_show_defaults_and_outputs(capsys):
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"adhesive-shell {a.__version__}"
    assert cli.main(["relax", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for piece in ("--nu NU geodesic frequency", "(default: 9)", "R/sigma (default: 0.75)",
                  "(default: 20000)", "(default: lbfgs)", "writes:", "DIR/shell.npz",
                  "DIR/view3d.png", "--export FILE"):
        assert piece in text, piece
    assert "(default: None)" not in text and "(default: False)" not in text
    for command, output in (("figure3", "DIR/figure3.json"), ("phase-diagram", "DIR/phase.npz"),
                            ("compress", "DIR/curve.csv"), ("reproduce", "DIR/table.md"),
                            ("fit", "--json FILE"), ("export", "STEM_CsX_CbY")):
        assert cli.main([command, "--help"]) == 0
        help_text = capsys.readouterr().out
        assert "writes:" in help_text and output in help_text, command


@pytest.mark.parametrize("error", [ValueError("internal shape mismatch"),
                                   RuntimeError("solver state corrupt")])
def test_an_internal_error_is_not_reported_as_bad_input(monkeypatch, tmp_path, capsys, error):
    from adhesive_shell import solve

    def broken(*args, **kwargs):
        raise error

    monkeypatch.setattr(solve, "relax", broken)
    argv = ["relax", "--cs", "150", "--cb", "9", "--nu", "2", "--out", str(tmp_path / "x")]
    with pytest.raises(type(error), match=str(error)):
        cli.run(argv)
    capsys.readouterr()
    assert cli.main(argv) == cli.EXIT_INTERNAL == 3
    err = capsys.readouterr().err
    assert "Traceback" in err and "adhesive-shell: error:" not in err
    assert f"internal error ({type(error).__name__}: {error})" in err


def test_bad_input_raised_by_a_check_is_bad_input(tmp_path):
    with pytest.raises(a.checks.BadInput, match="C_s"):
        cli.run(["relax", "--cs", "-1", "--cb", "9", "--out", str(tmp_path / "x")])


@pytest.mark.parametrize("args, text", [
    (["--cs", "-1", "--cb", "2"], "C_s"),
    (["--cs", "150", "--cb", "nan"], "C_b"),
    (["--cs", "150", "--cb", "2", "--nu", "0"], "nu"),
    (["--cs", "150", "--cb", "2", "--eps", "-3"], "eps"),
    (["--cs", "150", "--cb", "2", "--tol", "0"], "tol"),
    (["--cs", "150", "--cb", "2", "--export", "{out}/s.stl"], "--export must end in"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, text):
    args = [arg.format(out=tmp_path) for arg in args]
    proc = _program("relax", *args, "--out", str(tmp_path / "x"), timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and text in lines[0], proc.stderr
    assert not (tmp_path / "x" / "shell.npz").exists()


def test_fit_without_a_target_says_what_to_give(capsys):
    assert cli.main(["fit"]) == 2
    err = capsys.readouterr().err
    assert "give a shape file" in err and "--observables NAME=VALUE" in err
    assert len(err.strip().splitlines()) == 1


@pytest.fixture
def bad_files(tmp_path, relaxed):
    out, _ = relaxed
    good = (out / "shell.npz").read_bytes()
    paths = {}
    paths["truncated"] = tmp_path / "truncated.npz"
    paths["truncated"].write_bytes(good[: len(good) // 2])
    paths["pickled"] = tmp_path / "pickled.npz"
    np.savez(paths["pickled"], format_version=1, positions=np.array([{"x": 1}], dtype=object))
    paths["shape"] = tmp_path / "shape.npz"
    data = dict(np.load(out / "shell.npz"))
    data["positions"] = data["positions"][:, :2]
    np.savez(paths["shape"], **data)
    paths["neither"] = tmp_path / "neither.npz"
    np.savez(paths["neither"], a=np.ones(3))
    return paths


@pytest.mark.parametrize("name, match", [
    ("truncated", "truncated.npz.*not a complete .npz"),
    ("pickled", "pickled.npz.*Python objects"),
    ("shape", r"shape.npz.*'positions' must have shape \(\*, 3\), got \(92, 2\)"),
    ("neither", "neither.npz.*neither a shell.npz"),
])
def test_malformed_files_are_one_line_errors(bad_files, tmp_path, capsys, name, match):
    import re

    path = str(bad_files[name])
    with pytest.raises(a.checks.BadInput, match=match):
        archive.read_result(path)
    if name != "neither":
        with pytest.raises(a.checks.BadInput, match=match):
            archive.load_shell(path)
    pytest.importorskip("meshio")
    assert cli.main(["export", path, str(tmp_path / "o.vtu")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("adhesive-shell: error: ")
    assert re.search(match, lines[0]), lines[0]


def test_point_clouds_load_without_pickle(tmp_path):
    pts = np.random.default_rng(0).normal(size=(7, 3))
    np.save(tmp_path / "p.npy", pts)
    np.savez(tmp_path / "p.npz", points=pts, other=np.ones(2))
    np.savetxt(tmp_path / "p.txt", pts)
    np.savetxt(tmp_path / "p.csv", pts, delimiter=",")
    for suffix in ("npy", "npz", "txt", "csv"):
        np.testing.assert_allclose(archive.load_points(tmp_path / f"p.{suffix}"), pts,
                                   rtol=1e-15, err_msg=suffix)
    np.save(tmp_path / "obj.npy", np.array([pts], dtype=object), allow_pickle=True)
    (tmp_path / "cut.npy").write_bytes((tmp_path / "p.npy").read_bytes()[:100])
    np.save(tmp_path / "flat.npy", pts[:, :2])
    np.savez(tmp_path / "two.npz", a=pts, b=pts)
    for name, match in (("obj.npy", "Python objects"), ("cut.npy", "cut.npy"),
                        ("flat.npy", r"got shape \(7, 2\)"), ("two.npz", "name the points")):
        with pytest.raises(a.checks.BadInput, match=match):
            archive.load_points(tmp_path / name)


def test_load_phase_reads_what_save_phase_wrote(tmp_path):
    from adhesive_shell.sweep import PhaseDiagram, save_phase

    data = dict(shape_class=np.array([["a", "d"]]), ridges=np.array([[0, 5]]),
                converged=np.array([[True, False]]), E_tot=np.array([[-1.0, -2.0]]))
    pd = PhaseDiagram(C_s=np.array([100.0]), C_b=np.array([2.0, 4.0]), protocol="up", data=data,
                      positions=np.zeros((1, 2, 42, 3)))
    save_phase(tmp_path / "phase.npz", pd, nu=2, radius=0.75, eps=1.0)
    back, meta = archive.load_phase(tmp_path / "phase.npz")
    assert back.protocol == "up" and meta == {"nu": 2, "radius": 0.75, "eps": 1.0}
    for k, v in data.items():
        np.testing.assert_array_equal(back[k], v)
    np.testing.assert_array_equal(back.positions, pd.positions)
    assert archive.mesh_of(meta).n_beads == 42


def test_figure4_writes_branches_and_transition(tmp_path):
    out = tmp_path / "f4"
    rc = cli.main(["figure4", "--nu", "2", "--cb", "2:6:2", "--out", str(out), "--no-progress"])
    assert (out / "figure4.png").stat().st_size > 0
    record = json.loads((out / "figure4.json").read_text())
    assert record["C_b"] == [2.0, 4.0, 6.0]
    for branch in ("down", "up"):
        assert len(record[f"{branch}_E_tot"]) == 3
    t = record["transition"]
    assert set(t) >= {"discontinuous", "coexistence", "cb_star", "jumps", "reason"}
    # nu = 2 (42 beads) on 2:6:2 has no coexistence: no C_b*, and the reason why.
    assert t["cb_star"] is None and "no coexistence" in t["reason"]
    assert all(record["down_converged"] + record["up_converged"]) and rc == 0


def test_the_command_line_keeps_its_compiled_programs_and_loads_them(tmp_path):
    """A fresh cache directory (ADHESIVE_SHELL_CACHE, JAX's own setting
    unset) fills on the first run of ``relax``; a second run loads the
    programs from it and relaxes to the same numbers, to the bit. With
    ``off`` nothing is written."""
    from adhesive_shell.cache import default_directory

    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_PERSISTENT")
           and k != "JAX_COMPILATION_CACHE_DIR"}
    cache = tmp_path / "cache"
    runs = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        # The second run logs each program loaded from the cache, and each miss.
        logs = {"JAX_LOG_COMPILES": "1", "JAX_EXPLAIN_CACHE_MISSES": "1"} if k else {}
        proc = _program("relax", "--cs", "150", "--cb", "9", "--nu", "3", "--out", str(out),
                        env=dict(env, ADHESIVE_SHELL_CACHE=str(cache), **logs))
        assert proc.returncode == 0, proc.stderr
        runs.append(json.loads((out / "observables.json").read_text()))
        if k == 0:
            entries = sorted(p.name for p in cache.iterdir())
            assert len(entries) > 5
    assert sorted(p.name for p in cache.iterdir()) == entries   # nothing compiled anew
    assert proc.stderr.count("Persistent compilation cache hit") >= len(entries) // 2
    assert "PERSISTENT COMPILATION CACHE MISS" not in proc.stderr
    assert runs[0] == runs[1]
    off = tmp_path / "off"
    proc = subprocess.run(
        [sys.executable, "-c", "from adhesive_shell.cache import enable_compilation_cache as e; "
         "print(e())"], capture_output=True, text=True, timeout=120,
        env=dict(env, PYTHONPATH=ROOT, ADHESIVE_SHELL_CACHE="off", HOME=str(off)))
    assert proc.stdout.strip() == "None" and not off.exists()
    assert default_directory() == os.environ["JAX_COMPILATION_CACHE_DIR"]  # the tests' own
