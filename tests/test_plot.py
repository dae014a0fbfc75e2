"""Plotting helpers (adhesive_shell.plot): what they draw, and bad input."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import adhesive_shell as a  # noqa: E402
from adhesive_shell import plot  # noqa: E402
from adhesive_shell.observables import bead_energies  # noqa: E402
from adhesive_shell.sweep import PhaseDiagram  # noqa: E402


@pytest.fixture(scope="module")
def shell():
    mesh = a.icosphere(2, 0.75)
    x = a.initial_positions(mesh, 0, 0.03)
    return mesh, x, a.Params.create(80.0, 2.0)


def test_bead_values_by_name(shell):
    mesh, x, p = shell
    parts = bead_energies(x, p, mesh)
    total, label = plot.bead_values(x, mesh, "E_tot", params=p)
    np.testing.assert_allclose(total, sum(np.asarray(v) for v in parts.values()), rtol=1e-12)
    assert "epsilon" in label
    np.testing.assert_array_equal(plot.bead_values(x, mesh, "z")[0], x[:, 2])
    with pytest.raises(ValueError, match="needs the constants"):
        plot.bead_values(x, mesh, "E_b")
    with pytest.raises(ValueError, match="color='curvature'"):
        plot.bead_values(x, mesh, "curvature", params=p)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        plot.bead_values(x, mesh, np.ones(3))


def test_views_draw_every_triangle_with_one_colour_scale(shell):
    mesh, x, p = shell
    fig = plot.shell_views(x, mesh, color="E_b", params=p, title="t")
    side, bottom, bar = fig.axes
    for ax in (side, bottom):
        (polys,) = ax.collections
        assert len(polys.get_paths()) == mesh.n_faces
    values = np.asarray(bead_energies(x, p, mesh)["E_b"])
    lo, hi = bar.get_ylim()
    np.testing.assert_allclose([lo, hi], [values.min(), values.max()], rtol=1e-12)
    plt.close(fig)
    ax = plot.view3d(x, mesh, color="z")
    ax.figure.canvas.draw()  # 3D polygons are projected at draw time
    assert len(ax.collections[0].get_paths()) == mesh.n_faces
    plt.close(ax.figure)
    fig = plot.gallery(np.stack([x, x]), mesh, labels=["one", "two"])
    assert [ax.get_title() for ax in fig.axes[:2]] == ["one", "two"] and len(fig.axes) == 4
    plt.close(fig)
    with pytest.raises(ValueError, match="view="):
        plot.draw_view(plt.gca(), x, mesh.faces, "top")


def test_phase_map_marks_classes_and_unconverged_points():
    letters = np.array([["a", "b", "d"], ["c", "d", "a"]])
    data = dict(shape_class=letters, ridges=np.array([[0, 0, 4], [0, 5, 0]]),
                converged=np.array([[True, False, True], [True, True, True]]),
                H_over_R=np.arange(6.0).reshape(2, 3))
    pd = PhaseDiagram(C_s=np.array([100.0, 300.0]), C_b=np.array([2.0, 4.0, 8.0]),
                      protocol="down", data=data)
    ax = plot.phase_map(pd)
    image = ax.images[0].get_array()
    np.testing.assert_array_equal(image, [[0, 1, 3], [2, 3, 0]])
    assert sorted(t.get_text() for t in ax.texts) == ["4", "5"]
    (cross,) = [ln for ln in ax.lines if ln.get_label() == "not converged"]
    np.testing.assert_array_equal(np.c_[cross.get_xdata(), cross.get_ydata()], [[1, 0]])
    assert [t.get_text() for t in ax.get_xticklabels()] == ["2", "4", "8"]
    plt.close(ax.figure)
    ax = plot.phase_map(pd, "H_over_R")
    np.testing.assert_array_equal(ax.images[0].get_array(), data["H_over_R"])
    plt.close(ax.figure)
    with pytest.raises(ValueError, match="quantity"):
        plot.phase_map(pd, "volume")
