"""Figures 3-5 and ``reproduce``: files, summary contents, consistency with the
study they come from. Physics of the transition on the paper's mesh: the
transition C_b* does not depend on the C_b grid it is computed on."""

import json

import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell import cli
from adhesive_shell.paper import PAPER, markdown_table, reproduce, summarize
from adhesive_shell.sweep import branch_study
from adhesive_shell.transition import (SAME_SHAPE, branch_transition, coexistence_windows,
                                      critical_point)


@pytest.fixture(scope="module")
def small_study():
    return branch_study([200.0, 300.0, 500.0], [2.0, 4.0, 6.0, 8.0], a.icosphere(3, 0.75))


def test_study_is_the_branches_and_their_analysis(small_study):
    s = small_study
    assert s["down"].protocol == "down" and s["up"].protocol == "up"
    for i in range(3):
        row = {p: {k: v[i] for k, v in s[p].data.items()} for p in ("down", "up")}
        t = dict(s["transitions"][i])
        assert coexistence_windows(s["C_b"], row["down"], row["up"]) == t.pop("windows")
        # The windows where up's other continuation is a third minimum:
        # down against it, limited to where it differs from the chosen state.
        other = {k[len("other_"):]: v for k, v in row["up"].items() if k.startswith("other_")}
        apart = np.nan_to_num(row["up"]["distance_to_other"], nan=0.0) > SAME_SHAPE
        expected = [w for w in coexistence_windows(s["C_b"], row["down"], other)
                    if apart[(s["C_b"] >= w["C_b"][0]) & (s["C_b"] <= w["C_b"][1])].any()]
        assert t.pop("other_windows") == expected
        # No refine here: no search between grid points.
        assert "crossing" not in t
        assert branch_transition(s["C_b"], row["down"], row["up"]) == t
    expected = critical_point(s["C_s"], s["transitions"])
    assert json.dumps(expected, default=str) == json.dumps(s["critical"], default=str)


def test_summary_and_table(small_study):
    summary = summarize(small_study)
    assert summary["cb_star_cs300"] == small_study["transitions"][1]["cb_star"]
    assert set(summary["critical_point"]) >= {"C_b", "H_over_R", "C_s", "C_b_std",
                                              "H_over_R_std", "C_s_std"}
    assert [r["C_s"] for r in summary["rows"]] == [200.0, 300.0, 500.0]
    assert summary["converged"]["down"][1] == 12
    json.dumps(summary, allow_nan=False)  # NaN never written: null instead
    table = markdown_table(summary)
    assert table.count("\n|") >= 6 and f"| {PAPER['cb_star_cs300']:g} |" in table


def test_figure5_draws_the_spinodal_lines_in_the_plane(small_study):
    from adhesive_shell.paper import draw_figure5
    spin = [{"C_s": 300.0, "disc": 4.1, "ring": 5.2}, {"C_s": 200.0, "disc": 5.0, "ring": 5.6},
            {"C_s": 500.0, "disc": None, "ring": 4.4}]  # no disc limit found: not on its line
    fig = draw_figure5(small_study, cs_values=(200.0, 300.0), spinodals=spin)
    plane = fig.axes[1]
    lines = {ln.get_label(): ln for ln in plane.get_lines()}
    disc = lines["spinodal: disc stops being a minimum"]
    ring = lines["spinodal: ring stops being a minimum"]
    np.testing.assert_array_equal(disc.get_xdata(), [5.0, 4.1])
    np.testing.assert_array_equal(ring.get_xdata(), [5.6, 5.2, 4.4])
    np.testing.assert_array_equal(disc.get_ydata(), [200.0, 300.0])
    np.testing.assert_array_equal(ring.get_ydata(), [200.0, 300.0, 500.0])
    assert "ring joins the disc (no coexistence)" not in lines
    # A row where the ring branch joins the disc: a star there, off the ring's line.
    spin.append({"C_s": 100.0, "disc": 7.9, "ring": None, "junction": 7.89})
    plane = draw_figure5(small_study, cs_values=(200.0,), spinodals=spin).axes[1]
    lines = {ln.get_label(): ln for ln in plane.get_lines()}
    star = lines["ring joins the disc (no coexistence)"]
    np.testing.assert_array_equal(star.get_xdata(), [7.89])
    np.testing.assert_array_equal(star.get_ydata(), [100.0])
    np.testing.assert_array_equal(lines["spinodal: ring stops being a minimum"].get_ydata(),
                                  [200.0, 300.0, 500.0])
    # The end of another buckled branch: its own marker, not on the ring's line.
    spin.append({"C_s": 380.0, "disc": 3.5, "ring": None, "other_buckled": 3.57})
    plane = draw_figure5(small_study, cs_values=(200.0,), spinodals=spin).axes[1]
    lines = {ln.get_label(): ln for ln in plane.get_lines()}
    np.testing.assert_array_equal(lines["end of another buckled branch"].get_xdata(), [3.57])
    np.testing.assert_array_equal(lines["spinodal: ring stops being a minimum"].get_ydata(),
                                  [200.0, 300.0, 500.0])
    np.testing.assert_array_equal(lines["spinodal: disc stops being a minimum"].get_ydata(),
                                  [100.0, 200.0, 300.0, 380.0])
    # Verified minima: their coexistence interval and transition.
    spin.append({"C_s": 125.0, "disc": 6.1, "ring": None, "minima": [6.15, 6.85],
                 "minima_cb_star": 6.76})
    plane = draw_figure5(small_study, cs_values=(200.0,), spinodals=spin).axes[1]
    lines = {ln.get_label(): ln for ln in plane.get_lines()}
    np.testing.assert_array_equal(lines["two distinct minima (verified)"].get_xdata(),
                                  [6.15, 6.85])
    np.testing.assert_array_equal(lines["$C_b^*$ between minima"].get_ydata(), [125.0])


def test_figure5_draws_the_windows_by_kind_without_spinodals(small_study):
    from adhesive_shell.paper import _KIND_COLORS, draw_figure5
    given = {200.0: [dict(C_b=[5.0, 6.0], kind="ring formation", cb_star=5.6)],
             300.0: [dict(C_b=[2.75, 2.75], kind="other", cb_star=None),
                     dict(C_b=[4.25, 5.5], kind="ring formation", cb_star=4.97)],
             500.0: [dict(C_b=[2.0, 2.5], kind="symmetry breaking", cb_star=None)]}
    study = dict(small_study, transitions=[dict(t, windows=given[float(c)]) for c, t in
                                           zip(small_study["C_s"], small_study["transitions"])])
    fig = draw_figure5(study, cs_values=(200.0,))
    assert len(fig.axes) == 2
    lines = fig.axes[1].get_lines()
    labelled = {ln.get_label(): ln for ln in lines}
    for kind, (cs, lo, hi) in {"ring formation": (200.0, 5.0, 6.0), "other": (300.0, 2.75, 2.75),
                               "symmetry breaking": (500.0, 2.0, 2.5)}.items():
        line = labelled[kind]                     # the first window of each kind is labelled
        np.testing.assert_array_equal(line.get_xdata(), [lo, hi] if hi > lo else [lo])
        np.testing.assert_array_equal(np.unique(line.get_ydata()), [cs])
        assert line.get_color() == _KIND_COLORS[kind]
    ticks = sorted(float(ln.get_xdata()[0]) for ln in lines if ln.get_marker() == "|")
    assert ticks == [4.97, 5.6]                   # one C_b* tick per located window
    # Without windows (a study from before they existed): one panel.
    bare = dict(small_study, transitions=[{k: v for k, v in t.items() if k != "windows"}
                                          for t in small_study["transitions"]])
    assert len(draw_figure5(bare, cs_values=(200.0,)).axes) == 1


@pytest.mark.parametrize("n", ["3", "5"])
def test_figure_commands_write_png_and_json(tmp_path, n):
    out = tmp_path / f"f{n}"
    rc = cli.main([f"figure{n}", "--cs", "200,300", "--cb", "2:6:2", "--nu", "2",
                   "--out", str(out)])
    assert (out / f"figure{n}.png").stat().st_size > 0
    record = json.loads((out / f"figure{n}.json").read_text())
    assert [r["C_s"] for r in record["rows"]] == [200.0, 300.0]
    assert "critical_point" in record
    conv = all(all(r[f"{p}_converged"]) for r in record["rows"] for p in ("down", "up"))
    assert rc == (0 if conv else 1)


def test_reproduce_writes_everything(tmp_path):
    out = tmp_path / "repro"
    rows = [100.0, 300.0, 500.0, 700.0, 900.0] + [260.0, 280.0, 320.0, 340.0, 360.0, 380.0]
    summary = reproduce(out, rows, [3.0, 6.0], nu=2)
    for name in ("figure2.png", "figure3.png", "figure4.png", "figure5.png", "figure2.json",
                 "summary.json", "table.md", "down.npz", "up.npz"):
        assert (out / name).stat().st_size > 0, name
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["cb_star_cs300"] == summary["cb_star_cs300"]
    assert set(on_disk["figure2_classes"]) == {"(a)", "(b)", "(c)", "(d)", "(d')"}
    assert on_disk["settings"]["missing_rows"] == []
    with np.load(out / "up.npz") as d:
        assert d["E_tot"].shape == (11, 2) and str(d["protocol"]) == "up"
    # A rerun resumes from the chunks instead of recomputing.
    messages = []
    reproduce(out, rows, [3.0, 6.0], nu=2, progress=lambda d, t, m: messages.append(m))
    assert messages and all("loaded" in m for m in messages)


def test_transition_does_not_depend_on_the_grid():
    """Paper's mesh, C_s = 300: two C_b grids (steps 0.25 and 0.5, different
    ends) give the same C_b* within 0.02. The grid from 4.0 ends right where
    the disc snaps into a shallow ring, a saddle there: with the minimum check
    the down branch is pushed off it into the deep ring (H/R 0.20; "up" there is
    the same state, from either start: measured E_tot equal to 1e-13); without
    it down stays on the shallow ring (H/R 0.14) and "up" must take the deeper
    ring a fresh relaxation finds there (lower E_tot), or it would cross at
    4.46."""
    mesh = a.icosphere(9, 0.75)
    found, starts = [], []
    grids = (np.arange(4.0, 6.01, 0.25), np.arange(3.5, 6.51, 0.5), np.arange(4.0, 6.01, 0.25))
    for n, cb in enumerate(grids):
        study = branch_study([300.0], cb, mesh, check_minima=n < 2)
        assert study["down"]["converged"].all() and study["up"]["converged"].all()
        t = study["transitions"][0]
        assert t["discontinuous"] and t["cb_star"] is not None, t["reason"]
        assert t["jumps"]["E_s"] > 0 and t["jumps"]["E_b"] > 0 and t["jumps"]["W"] < 0
        found.append(t["cb_star"])
        starts.append(str(study["up"]["start"][0, 0]))
        if n == 0:
            down, up = study["down"], study["up"]
            assert down["pushes"][0, 0] >= 1 and down["H_over_R"][0, 0] > 0.19
            assert up["E_tot"][0, 0] == pytest.approx(down["E_tot"][0, 0], rel=1e-9)
        if n == 2:
            assert study["down"]["H_over_R"][0, 0] < 0.15
            assert study["up"]["H_over_R"][0, 0] > 0.19
    assert starts[2] == "fresh", starts
    assert abs(found[0] - found[1]) < 0.02 and abs(found[0] - found[2]) < 0.02, found
