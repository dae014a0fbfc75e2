"""adhesive_shell.exporting (the export function): VTU / PLY / OBJ files read back with meshio."""

import builtins

import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell.observables import bead_energies
from adhesive_shell.solve import initial_positions
from adhesive_shell.sweep import PhaseDiagram

meshio = pytest.importorskip("meshio")


@pytest.fixture(scope="module")
def shell():
    mesh = a.icosphere(2, 0.75)
    x = initial_positions(mesh, 3, 0.05)
    x[:, 2] -= 0.1 * x[:, 2] ** 2  # not the reference sphere: displacement is not zero
    return mesh, x, a.Params.create(120.0, 4.0, sigma=1.0)


def _expected(mesh, x, p):
    parts = {k: np.asarray(v, np.float64) for k, v in bead_energies(x, p, mesh).items()}
    parts["E_tot"] = parts["E_s"] + parts["E_b"] + parts["W"]
    ref = initial_positions(mesh, 0, 0.0)
    ref[:, :2] += x[:, :2].mean(0) - ref[:, :2].mean(0)
    parts["displacement"] = x - ref
    return parts


def test_vtu_holds_points_triangles_energies_and_displacement(tmp_path, shell):
    mesh, x, p = shell
    path = a.export(tmp_path / "sub" / "shape.vtu", x, mesh, params=p,
                    point_data={"label": np.arange(mesh.n_beads, dtype=np.float64)})
    assert path == str(tmp_path / "sub" / "shape.vtu")
    m = meshio.read(path)
    np.testing.assert_array_equal(m.points, x)
    (cells,) = m.cells
    assert cells.type == "triangle"
    np.testing.assert_array_equal(cells.data, np.asarray(mesh.faces))
    want = _expected(mesh, x, p)
    assert set(m.point_data) == {*want, "label"}
    for k, v in want.items():
        np.testing.assert_allclose(m.point_data[k], v, rtol=1e-12, atol=1e-15, err_msg=k)
    np.testing.assert_array_equal(m.point_data["label"], np.arange(mesh.n_beads))
    # the per-bead energies sum to the shell's energies
    total = float(a.PAPER_SCENE.energy(x, p, mesh))
    np.testing.assert_allclose(m.point_data["E_tot"].sum(), total, rtol=1e-10)
    assert np.abs(m.point_data["displacement"]).max() > 1e-3


def test_ply_splits_vectors_and_obj_holds_geometry_only(tmp_path, shell):
    mesh, x, p = shell
    want = _expected(mesh, x, p)
    m = meshio.read(a.export(tmp_path / "shape.ply", x, mesh, params=p))
    np.testing.assert_array_equal(m.points, x)
    np.testing.assert_array_equal(m.cells[0].data, np.asarray(mesh.faces))
    assert set(m.point_data) == {"E_s", "E_b", "W", "E_tot", "displacement_x",
                                 "displacement_y", "displacement_z"}
    for i, axis in enumerate("xyz"):
        np.testing.assert_allclose(m.point_data[f"displacement_{axis}"],
                                   want["displacement"][:, i], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(m.point_data["E_b"], want["E_b"], rtol=1e-12, atol=1e-15)

    m = meshio.read(a.export(tmp_path / "shape.obj", x, mesh, params=p))
    np.testing.assert_allclose(m.points, x, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(m.cells[0].data, np.asarray(mesh.faces))
    assert not m.point_data
    with pytest.raises(ValueError, match="obj file holds no per-vertex data"):
        a.export(tmp_path / "shape.obj", x, mesh, point_data={"a": np.ones(mesh.n_beads)})


def test_relaxation_batch_and_phase_diagram_write_one_file_per_member(tmp_path, shell):
    mesh, x, p = shell
    params = a.Params.create([100.0, 200.0], [3.0, 6.0])
    z = np.zeros(2)
    batch = a.Relaxation(positions=np.stack([x, x + [0, 0, 0.01]]), energies={}, E_tot=z,
                         converged=z == 0, status=z.astype(int), iterations=z.astype(int),
                         n_evals=z.astype(int), max_grad=z, params=params)
    paths = a.export(tmp_path / "b.vtu", batch, mesh)
    assert paths == [str(tmp_path / "b_0.vtu"), str(tmp_path / "b_1.vtu")]
    m1 = meshio.read(paths[1])
    np.testing.assert_array_equal(m1.points, x + [0, 0, 0.01])
    np.testing.assert_allclose(m1.point_data["E_s"], _expected(mesh, x + [0, 0, 0.01],
                                                               params[1])["E_s"], rtol=1e-12)
    # without constants: no energies, still the displacement
    m = meshio.read(a.export(tmp_path / "plain.vtu", x, mesh))
    assert set(m.point_data) == {"displacement"}

    cs, cb = np.array([100.0, 300.0]), np.array([2.0, 4.0, 8.0])
    positions = np.broadcast_to(x, (2, 3, *x.shape)).copy()
    positions[1, 2, :, 2] += 0.5
    pd = PhaseDiagram(C_s=cs, C_b=cb, protocol="down", data={}, positions=positions)
    paths = a.export(tmp_path / "grid" / "s.ply", pd, mesh, eps=1.0, sigma=1.0)
    assert len(paths) == 6 and paths[5] == str(tmp_path / "grid" / "s_Cs300_Cb8.ply")
    m = meshio.read(paths[5])
    np.testing.assert_array_equal(m.points, positions[1, 2])
    want = _expected(mesh, positions[1, 2], a.Params.create(300.0, 8.0))
    np.testing.assert_allclose(m.point_data["W"], want["W"], rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError, match="kept no positions"):
        a.export(tmp_path / "s.vtu", PhaseDiagram(C_s=cs, C_b=cb, protocol="down", data={}),
                 mesh)


@pytest.mark.parametrize("kwargs, match", [
    (dict(path="shape.stl"), "must end in one of .vtu, .ply, .obj"),
    (dict(shape=np.zeros((5, 3))), r"shape \(\.\.\., 42, 3\)"),
    (dict(point_data={"a": np.ones(3)}), r"point_data\['a'\] must have shape \(42,\)"),
    (dict(mesh="mesh"), "mesh must be"),
])
def test_bad_arguments(tmp_path, shell, kwargs, match):
    mesh, x, p = shell
    args = dict(path=str(tmp_path / "s.vtu"), shape=x, mesh=mesh)
    args.update(kwargs)
    if not args["path"].startswith(str(tmp_path)):
        args["path"] = str(tmp_path / args["path"])
    with pytest.raises(ValueError, match=match):
        a.export(args.pop("path"), args.pop("shape"), args.pop("mesh"), **args)


def test_missing_meshio_names_the_extra(tmp_path, shell, monkeypatch):
    mesh, x, _ = shell
    real_import = builtins.__import__

    def no_meshio(name, *args, **kwargs):
        if name == "meshio":
            raise ImportError("No module named 'meshio'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_meshio)
    with pytest.raises(ImportError, match=r"pip install 'adhesive_shell\[export\]'"):
        a.export(tmp_path / "s.vtu", x, mesh)
