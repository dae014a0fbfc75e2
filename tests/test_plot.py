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
    fig = plot.view3d(x, mesh, color="z")
    fig.canvas.draw()  # 3D polygons are projected at draw time
    assert len(fig.axes[0].collections[0].get_paths()) == mesh.n_faces
    np.testing.assert_allclose(fig.axes[1].get_ylim(), [x[:, 2].min(), x[:, 2].max()])
    plt.close(fig)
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
    (ax,) = plot.phase_map(pd).axes
    image = ax.images[0].get_array()
    np.testing.assert_array_equal(image, [[0, 1, 3], [2, 3, 0]])
    assert sorted(t.get_text() for t in ax.texts) == ["4", "5"]
    (cross,) = [ln for ln in ax.lines if ln.get_label() == "not converged"]
    np.testing.assert_array_equal(np.c_[cross.get_xdata(), cross.get_ydata()], [[1, 0]])
    assert [t.get_text() for t in ax.get_xticklabels()] == ["2", "4", "8"]
    plt.close(ax.figure)
    ax = plot.phase_map(pd, "H_over_R").axes[0]
    np.testing.assert_array_equal(ax.images[0].get_array(), data["H_over_R"])
    plt.close(ax.figure)
    with pytest.raises(ValueError, match="quantity"):
        plot.phase_map(pd, "volume")


def _diagram():
    data = dict(shape_class=np.array([["a", "d"]]), ridges=np.array([[0, 5]]),
                converged=np.array([[True, True]]), H_over_R=np.array([[0.1, 0.2]]))
    return PhaseDiagram(C_s=np.array([100.0]), C_b=np.array([2.0, 4.0]), protocol="up",
                        data=data)


def _compression():
    from adhesive_shell.compress import Compression

    k = np.arange(1.0, 6.0)
    return Compression(C_s=150.0, C_b=9.0, radius=0.75, mean_spring_length=0.3,
                       thickness_h=0.05, plate_height=2.0 - 0.01 * k, travel=0.01 * k,
                       force=np.array([1.0, 2.0, 3.0, 1.0, 1.5]), indentation=0.01 * k,
                       Delta=0 * k, top_lift=0 * k, bottom_lift=0 * k,
                       converged=np.array([True, True, True, False, True]),
                       max_grad=0 * k, iterations=0 * k)


@pytest.mark.parametrize("draw", [
    lambda m, x, p: plot.shell_views(x, m, color="E_b", params=p),
    lambda m, x, p: plot.single_view(x, m, "bottom"),
    lambda m, x, p: plot.view3d(x, m),
    lambda m, x, p: plot.gallery(np.stack([x, x]), m),
    lambda m, x, p: plot.side_and_bottom(x, m.faces),
    lambda m, x, p: plot.draw_view(plt.figure().add_subplot(), x, m.faces),
    lambda m, x, p: plot.view3d(x, m, ax=plt.figure().add_subplot(projection="3d")),
    lambda m, x, p: plot.phase_map(_diagram()),
    lambda m, x, p: plot.phase_map(_diagram(), "H_over_R", ax=plt.figure().add_subplot()),
    lambda m, x, p: plot.compression_figure(_compression()),
], ids=["shell_views", "single_view", "view3d", "gallery", "side_and_bottom", "draw_view",
        "view3d-ax", "phase_map", "phase_map-ax", "compression_figure"])
def test_every_drawing_function_returns_a_figure(shell, draw):
    from matplotlib.figure import Figure

    mesh, x, p = shell
    fig = draw(mesh, x, p)
    assert type(fig) is Figure
    assert fig.axes
    plt.close("all")


def test_relax_figures_have_full_titles_and_colour_bars(shell, tmp_path):
    mesh, x, p = shell
    z = np.zeros(())
    r = a.Relaxation(positions=x, energies={}, E_tot=z, converged=z > 0, status=z.astype(int) + 1,
                     iterations=z.astype(int), n_evals=z.astype(int), max_grad=z, params=p)
    obs = dict(C_s=80.0, C_b=2.0, shape_class="d", ridges=5, Delta=0.0123, H_over_R=0.456,
               E_tot=-10.0, E_s=1.0, E_b=2.0, W=-13.0, converged=False,
               message="not converged: iteration limit reached")
    figs = plot.relax_figures(r, mesh, obs, color="E_s")
    assert sorted(figs) == ["bottom", "side", "view3d"]
    values = np.asarray(bead_energies(x, p, mesh)["E_s"])
    for name, fig in figs.items():
        main, bar = fig.axes  # the view and its colour bar
        title = main.get_title()
        for text in ("C_s=80", "C_b=2", "class d (k=5)", "Delta=0.0123", "H/R=0.456",
                     "W=-13.000", "NOT CONVERGED: iteration limit reached"):
            assert text in title.replace("\n", " "), (name, title)
        assert "not converged: not converged" not in title.lower()
        assert "stretching energy" in bar.get_ylabel()
        if name != "view3d":
            np.testing.assert_allclose(bar.get_ylim(), [values.min(), values.max()],
                                       rtol=1e-12)
    path = plot.save_figure(figs["side"], tmp_path / "side.png")
    assert (tmp_path / "side.png").stat().st_size > 0 and path == tmp_path / "side.png"
    assert not plt.fignum_exists(figs["side"].number)
    plain = plot.relax_figures(x, mesh)  # no colour: no colour bar
    assert [len(f.axes) for f in plain.values()] == [1, 1, 1]
    plt.close("all")
