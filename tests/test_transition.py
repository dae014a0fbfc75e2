"""Transition analysis on synthetic branches with a known answer."""

import numpy as np
import pytest

from adhesive_shell.transition import branch_transition, critical_point

CB = np.arange(2.0, 10.01, 0.5)


def _branches(cs, cs_c=210.0, cb_star=5.25, half_width=1.25, slope=0.02):
    """Two branches crossing at cb_star with an H/R jump sqrt(2e-4 (cs - cs_c))."""
    jump = np.sqrt(max(2e-4 * (cs - cs_c), 0.0))
    h_disc = 0.10 + 0.01 * (10 - CB)
    h_buck = h_disc + jump
    coexist = np.abs(CB - cb_star) <= half_width if jump > 0 else np.zeros_like(CB, bool)
    # down: disc above the lower spinodal; up: buckled below the upper spinodal.
    down_h = np.where(CB >= cb_star - half_width, h_disc, h_buck) if jump > 0 else h_disc
    up_h = np.where(CB <= cb_star + half_width, h_buck, h_disc) if jump > 0 else h_disc
    e_disc = -300 - 5 * CB
    e_buck = e_disc + slope * (CB - cb_star)  # lower than the disc below cb_star
    branch = lambda h, on_buckled: {
        "H_over_R": h, "Delta": 0.1 * h, "E_s": 10 + h, "E_b": 60 - h, "W": -400 + 0 * h,
        "E_tot": np.where(on_buckled, e_buck, e_disc), "converged": np.ones_like(CB, bool),
        "shape_class": np.where(on_buckled, "c", "b")}
    return branch(down_h, down_h != h_disc), branch(up_h, up_h != h_disc), coexist, jump


def test_branch_transition_finds_crossing_and_jump():
    down, up, coexist, jump = _branches(500.0)
    t = branch_transition(CB, down, up)
    assert t["discontinuous"]
    assert t["coexistence"] == (CB[coexist].min(), CB[coexist].max())
    np.testing.assert_allclose(t["cb_star"], 5.25, rtol=1e-12)
    np.testing.assert_allclose(t["jumps"]["H_over_R"], jump, rtol=1e-12)
    np.testing.assert_allclose(t["jumps"]["E_tot"], 0.0, atol=1e-12)  # branches cross
    np.testing.assert_allclose(t["jumps"]["E_s"], jump, rtol=1e-12)
    np.testing.assert_allclose(t["jumps"]["E_b"], -jump, rtol=1e-12)


def test_continuous_row_has_no_transition():
    down, up, _, _ = _branches(150.0)
    t = branch_transition(CB, down, up)
    assert not t["discontinuous"] and t["cb_star"] is None and t["reason"]


def test_by_class_false_keeps_a_buckled_branch_that_flattens_into_a_deep_disc():
    # The buckled branch turns class b (centre lift below the ring threshold)
    # before its E_tot crosses the disc's: by class the crossing is cut off.
    down, up, coexist, jump = _branches(500.0)
    up["shape_class"] = np.where(CB >= 5.0, "b", up["shape_class"])
    assert branch_transition(CB, down, up)["cb_star"] is None
    t = branch_transition(CB, down, up, by_class=False)
    assert t["discontinuous"]
    assert t["coexistence"] == (CB[coexist].min(), CB[coexist].max())
    np.testing.assert_allclose(t["cb_star"], 5.25, rtol=1e-12)
    np.testing.assert_allclose(t["jumps"]["H_over_R"], jump, rtol=1e-12)
    # Branches that are the same shape (H/R equal) never coexist, whatever the class.
    same = dict(down, shape_class=np.full(CB.shape, "c"))
    assert not branch_transition(CB, down, same, by_class=False)["discontinuous"]


def test_unconverged_points_do_not_count_as_coexistence():
    down, up, coexist, _ = _branches(500.0)
    down["converged"] = down["converged"] & ~coexist
    t = branch_transition(CB, down, up)
    assert not t["discontinuous"]


def test_critical_point_recovers_mean_field_onset():
    cs = np.array([300.0, 500.0, 700.0, 900.0])
    rows = [branch_transition(CB, *_branches(c)[:2]) for c in cs]
    cp = critical_point(cs, rows)
    np.testing.assert_allclose(cp["C_s"], 210.0, rtol=1e-9)
    np.testing.assert_allclose(cp["C_b"], 5.25, rtol=1e-9)
    assert cp["C_s_std"] < 1e-6 and cp["reason"] is None
    assert cp["rows"] == [300.0, 500.0, 700.0]  # the three nearest the onset


def test_critical_point_fits_only_rows_near_the_onset():
    """Far rows where the jump no longer follows the law do not bias the fit;
    the continuous row below brackets the onset."""
    cs = np.array([150.0, 300.0, 400.0, 500.0, 900.0])
    rows = [branch_transition(CB, *_branches(c)[:2]) for c in cs]
    rows[-1]["jumps"] = dict(rows[-1]["jumps"], H_over_R=0.01)  # saturated, off the law
    cp = critical_point(cs, rows)
    np.testing.assert_allclose(cp["C_s"], 210.0, rtol=1e-9)
    assert cp["bracket"] == (150.0, 300.0)
    everything = critical_point(cs, rows, n_fit=4)
    assert not abs(everything["C_s"] - 210.0) < 10  # a fit over every row: off, or none


@pytest.mark.parametrize("n_fit", [1, 2.5, True])
def test_critical_point_rejects_bad_n_fit(n_fit):
    with pytest.raises(ValueError, match="n_fit"):
        critical_point([300.0], [None], n_fit=n_fit)


def test_critical_point_needs_two_rows():
    rows = [branch_transition(CB, *_branches(500.0)[:2])]
    cp = critical_point([500.0], rows)
    assert np.isnan(cp["C_s"]) and "two" in cp["reason"]


def test_two_different_discs_are_not_coexistence():
    down, up, _, _ = _branches(500.0)
    up["shape_class"] = np.full(len(CB), "b")  # up differs in H/R but is a disc too
    t = branch_transition(CB, down, up)
    assert not t["discontinuous"] and "unbuckled" in t["reason"]


def test_sphere_against_buckled_is_coexistence():
    down, up, coexist, _ = _branches(500.0)
    down["shape_class"] = np.where(down["shape_class"] == "b", "a", down["shape_class"])
    t = branch_transition(CB, down, up)
    assert t["discontinuous"] and t["coexistence"] == (CB[coexist].min(), CB[coexist].max())


def test_unsorted_cb_rejected():
    down, up, _, _ = _branches(500.0)
    with pytest.raises(ValueError, match="increasing"):
        branch_transition(CB[::-1], down, up)
