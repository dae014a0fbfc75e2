"""Transition analysis on synthetic branches with a known answer: branches
built to the mean-field law the critical-point fit assumes, and branches
followed on a Landau free energy with an exact first-order transition and
critical point, mean field or not (docs/guide/phase-diagrams.md, "How well
the critical-point fit does on a known case")."""

import numpy as np
import pytest

from adhesive_shell.sweep import DEFAULT_CB, PhaseDiagram, row_transitions, study_from_branches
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
    # A fit over every row takes in the saturated one, whose small jump makes
    # the fitted slope negative: no critical point, said so (not a wrong number).
    everything = critical_point(cs, rows, n_fit=4)
    assert np.isnan(everything["C_s"]) and "does not shrink" in everything["reason"]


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


# ---------------------------------------------------------------------------
# A known first-order transition the analysis did not generate: Landau.
#
# Order parameter m (the H/R gap of a buckled shell), free energy
#     f(m; t, h) = m^4/4 + t m^2/2 - h m,
# with t = -T0 sign(x) (|x| / X0)^(2 beta), x = C_s - CS_C (t < 0 above CS_C),
# and field h = G (C_b*(C_s) - C_b), C_b*(C_s) = CB_C + CB_SLOPE x. Exactly:
# for t < 0 two minima coexist where |h| < h_s = 2 (-t/3)^(3/2) (the
# spinodals), they have equal f at h = 0 (f is even under m, h -> -m, -h), so
# the transition is at C_b = C_b*(C_s), and there m = -sqrt(-t) (disc) and
# +sqrt(-t) (buckled): the H/R jump is 2 K_H sqrt(-t) = 2 K_H sqrt(T0)
# (x / X0)^beta. beta = 1/2 is mean field (jump^2 linear in C_s, the law
# critical_point fits); other beta are not. For t >= 0 there is one minimum
# (continuous). Each branch is followed as the sweeps do: "down" from the
# disc at the largest C_b to smaller C_b, "up" from the buckled state at the
# smallest C_b, each grid point starting where the previous ended and sliding
# downhill to the first stationary point (a minimum), so a branch jumps at the
# first grid point past its spinodal.
# ---------------------------------------------------------------------------

CS_C, CB_C, CB_SLOPE = 210.0, 6.0, 0.005
T0, X0, G, K_H, E_SCALE = 0.12, 40.0, 0.01, 0.1, 100.0
TOY_CB = np.asarray(DEFAULT_CB)  # the default C_b axis of branch_study, step 0.25
TOY_CS = (150.0, 200.0, 230.0, 250.0, 270.0, 300.0, 400.0)  # CS_C = 210 between 200 and 230


def _landau_t(cs, beta):
    x = cs - CS_C
    return -np.sign(x) * T0 * (abs(x) / X0) ** (2 * beta)


def _toy_cb_star(cs):
    return CB_C + CB_SLOPE * (cs - CS_C)


def _h_over_r_background(cb):
    return 0.12 + 0.004 * (12.0 - cb)


def _stationary(t, h):
    """The real roots of f'(m) = m^3 + t m - h, ascending, Newton-polished."""
    r = np.roots([1.0, 0.0, t, -h])
    m = np.sort(r[np.abs(r.imag) < 1e-7].real)
    for _ in range(4):
        m = m - (m ** 3 + t * m - h) / (3 * m ** 2 + t)
    return m


def _follow(t, hs, m):
    out = []
    for h in hs:
        roots, slope = _stationary(t, h), m ** 3 + t * m - h
        m = roots[roots > m].min() if slope < 0 else roots[roots < m].max() if slope > 0 else m
        assert 3 * m * m + t > 0  # a minimum
        out.append(m)
    return np.array(out)


def _toy_observables(cs, m, beta):
    t, h = _landau_t(cs, beta), G * (_toy_cb_star(cs) - TOY_CB)
    return {"H_over_R": _h_over_r_background(TOY_CB) + K_H * m, "Delta": 1e-3 + 0.05 * m * m,
            "E_s": 10 + E_SCALE * m ** 4 / 4, "E_b": 60 + E_SCALE * t * m ** 2 / 2,
            "W": -370 - 5 * TOY_CB - E_SCALE * h * m,
            "E_tot": -300 - 5 * TOY_CB + E_SCALE * (m ** 4 / 4 + t * m ** 2 / 2 - h * m),
            "converged": np.ones(TOY_CB.shape, bool), "shape_class": np.where(m > 0, "c", "b")}


def _toy_row(cs, beta):
    """(down, up, m_down, m_up) on TOY_CB for one C_s."""
    t, h = _landau_t(cs, beta), G * (_toy_cb_star(cs) - TOY_CB)
    m_down = _follow(t, h[::-1], -10.0)[::-1]  # from the largest C_b (most negative h)
    m_up = _follow(t, h, 10.0)
    return _toy_observables(cs, m_down, beta), _toy_observables(cs, m_up, beta), m_down, m_up


def _toy_diagrams(beta):
    rows = [_toy_row(c, beta) for c in TOY_CS]
    return [PhaseDiagram(C_s=np.array(TOY_CS), C_b=TOY_CB, protocol=p,
                         data={n: np.stack([r[k][n] for r in rows]) for n in rows[0][k]})
            for k, p in ((0, "down"), (1, "up"))]


def _toy_exact(cs, beta):
    """Exact C_b*, coexistence interval (spinodals), H/R jump and mean H/R at C_b*."""
    t = _landau_t(cs, beta)
    half = 2 * (-t / 3) ** 1.5 / G
    star = _toy_cb_star(cs)
    return star, (star - half, star + half), 2 * K_H * np.sqrt(-t), _h_over_r_background(star)


def _toy_bands(cs, beta):
    """Error bounds of grid-linear interpolation for one row, from the exact
    derivatives on the grid interval [c_j, c_j+1] that holds the exact C_b*.

    Linear interpolation of a C^2 function u on a step D errs by at most
    D^2/8 max|u''|; the root of the interpolated E_tot(down) - E_tot(up) is
    then off by at most D^2/8 max|dE''| / |secant slope|. Along a branch
    dm/dC_b = -G / (3 m^2 + t), d2m/dC_b2 = -6 G^2 m / (3 m^2 + t)^3 and
    d2E/dC_b2 = -E_SCALE G^2 / (3 m^2 + t) (the backgrounds are linear).
    Returns (j, C_b* band, jump band, mean-H/R band); a 1e-12 round-off
    allowance is added to each."""
    t = _landau_t(cs, beta)
    star = _toy_cb_star(cs)
    j = int(np.searchsorted(TOY_CB, star)) - 1
    lo, hi = TOY_CB[j], TOY_CB[j + 1]
    step = hi - lo
    roots = [_stationary(t, G * (star - c)) for c in np.linspace(lo, hi, 2001)]
    assert all(len(r) == 3 for r in roots)  # both minima exist on the whole interval
    m_down, m_up = np.array([r[0] for r in roots]), np.array([r[2] for r in roots])
    curv_d, curv_u = 3 * m_down ** 2 + t, 3 * m_up ** 2 + t
    d2m = lambda m, c: np.max(np.abs(6 * G * G * m / c ** 3))
    dE2 = np.max(np.abs(E_SCALE * G * G * (1 / curv_u - 1 / curv_d)))

    def gap(c):  # exact E_tot(down) - E_tot(up) at C_b = c
        r = _stationary(t, G * (star - c))
        f = lambda m: m ** 4 / 4 + t * m ** 2 / 2 - G * (star - c) * m
        return E_SCALE * (f(r[0]) - f(r[2]))

    secant = abs(gap(hi) - gap(lo)) / step
    band_cb = step ** 2 / 8 * dE2 / secant + 1e-12
    interp = step ** 2 / 8 * (d2m(m_down, curv_d) + d2m(m_up, curv_u))
    slope_diff = np.max(np.abs(G / curv_u - G / curv_d))  # |(m_up - m_down)'|
    slope_sum = np.max(np.abs(G / curv_u + G / curv_d))   # |(m_up + m_down)'|
    band_jump = K_H * (interp + slope_diff * band_cb) + 1e-12
    band_mean = 0.004 * band_cb + K_H / 2 * (interp + slope_sum * band_cb) + 1e-12
    return j, band_cb, band_jump, band_mean


@pytest.mark.parametrize("beta", [0.5, 1 / 3, 1.0])
def test_toy_branches_follow_the_exact_minima(beta):
    """The toy itself: inside the exact spinodals (|h| < h_s) f' has three
    roots and each branch is on its own minimum (down the smallest, up the
    largest); outside, both are on the only one. No grid point lies within
    1e-6 of a spinodal, so the grid coexistence below is unambiguous."""
    for cs in TOY_CS:
        t = _landau_t(cs, beta)
        h = G * (_toy_cb_star(cs) - TOY_CB)
        h_s = 2 * (-t / 3) ** 1.5 if t < 0 else 0.0
        assert np.all(np.abs(np.abs(h) - h_s) > 1e-6 * G)
        _, _, m_down, m_up = _toy_row(cs, beta)
        for hk, md, mu in zip(h, m_down, m_up):
            roots = _stationary(t, hk)
            if abs(hk) < h_s:
                assert len(roots) == 3 and (md, mu) == (roots[0], roots[2])
            else:
                assert len(roots) == 1 and md == mu == roots[0]


@pytest.mark.parametrize("beta", [0.5, 1 / 3, 1.0])
def test_row_transitions_on_a_known_first_order_transition(beta):
    """Every row of the Landau toy, through ``sweep.row_transitions`` on two
    PhaseDiagrams: rows below CS_C continuous; above it the coexistence range
    is exactly the grid points strictly between the spinodals, C_b* is the
    exact h = 0 within the interpolation bound of ``_toy_bands`` (bounds
    6e-7 to 5.5e-3 on this 0.25 grid, errors 1e-9 to 4.3e-4), the H/R jump is 2 K_H sqrt(-t) and the mean
    H/R at C_b* the background's within theirs, and E_tot does not jump."""
    down, up = _toy_diagrams(beta)
    rows = row_transitions(down, up)
    for cs, t in zip(TOY_CS, rows):
        if cs < CS_C:
            assert not t["discontinuous"] and t["cb_star"] is None and t["coexistence"] is None
            continue
        star, (lo, hi), jump, h_mean = _toy_exact(cs, beta)
        inside = TOY_CB[(TOY_CB > lo) & (TOY_CB < hi)]
        assert t["discontinuous"] and t["reason"] is None
        assert t["coexistence"] == (inside.min(), inside.max())
        j, band_cb, band_jump, band_mean = _toy_bands(cs, beta)
        # Sharp enough to tell interpolation from a grid rule: the exact C_b*
        # is 0.025 or 0.075 off its interval's midpoint, the band at most 0.0055.
        assert band_cb < 0.05 * (TOY_CB[j + 1] - TOY_CB[j])
        assert TOY_CB[j] <= t["cb_star"] <= TOY_CB[j + 1]
        assert abs(t["cb_star"] - star) <= band_cb, (cs, t["cb_star"] - star, band_cb)
        assert abs(t["jumps"]["H_over_R"] - jump) <= band_jump, (cs, t["jumps"], jump)
        assert abs(t["H_at_transition"] - h_mean) <= band_mean
        # C_b* is the root of the interpolated E_tot difference: no E_tot jump there.
        assert abs(t["jumps"]["E_tot"]) <= 1e-10


def _zero_of_line(x, y):
    """Where the least-squares line through (x, y) is zero (numpy.polyfit)."""
    slope, intercept = np.polyfit(x, y, 1)
    return -intercept / slope


@pytest.mark.parametrize("beta, bias_per_step", [(0.5, 0.0), (1 / 3, -0.8809), (1.0, 0.8333)])
def test_critical_point_fit_on_a_known_critical_point(beta, bias_per_step):
    """``critical_point`` (through ``sweep.study_from_branches``) on the Landau
    toy, whose critical point is exactly (C_s, C_b, H/R) = (210, 6, 0.144).

    The fit assumes jump(H/R)^2 linear in C_s (mean field, beta = 1/2). On
    rows at C_s,c + d, 2d, 3d (here d = 20: rows 230, 250, 270) a jump
    ~ (C_s - C_s,c)^beta gives the zero of the line through (k, k^(2 beta)),
    k = 1, 2, 3, times d: a bias of 0 for beta = 1/2, -0.881 d for
    beta = 1/3 (the line through the exact jumps reaches zero at 192.4, the
    analysis's fit at 192.5, against 210: jump^2 concave, the line reaches
    zero too early) and +0.833 d for beta = 1 (226.7, the fit 226.9: convex,
    too late). The bias is proportional to the distance of the fitted rows
    from the critical point, and the reported standard error does not
    contain it: for beta = 1/3 it is 3.1 (the scatter of three points about
    a line), the bias 5.7 of them (beta = 1: 4.0 and 4.3), and the estimate
    lies below C_s = 200, a row the analysis itself finds continuous. The model-free ``bracket`` (200, 230)
    holds the exact 210 whatever beta. For beta = 1/2 the fit is off only by
    the C_b grid's interpolation of the jumps (0.14 here on the 0.25 grid,
    inside the bound propagated from ``_toy_bands``; the reported standard
    error, 0.05, does not contain that either).

    The estimate is checked against the line through the *exact* jumps of the
    fitted rows, within the range that line's zero takes over every corner of
    the box of jump errors (a box of jump^2 too, the jumps being positive; the
    zero of a least-squares line is a ratio of linear functions of the data,
    so its extremes over a box are at corners);
    C_b,c and (H/R)_c against the exact lines of C_b* and of the mean H/R at
    C_b* over C_s, evaluated at the estimate, within the least-squares weights
    times the rows' bands."""
    down, up = _toy_diagrams(beta)
    cp = study_from_branches(down, up)["critical"]
    assert cp["reason"] is None and cp["rows"] == [230.0, 250.0, 270.0]
    assert cp["bracket"] == (200.0, 230.0) and cp["bracket"][0] < CS_C < cp["bracket"][1]
    x = np.array(cp["rows"])
    exact = [_toy_exact(c, beta) for c in x]
    bands = [_toy_bands(c, beta) for c in x]
    jumps = np.array([e[2] for e in exact])
    d_jump = np.array([b[2] for b in bands])
    step = x[0] - CS_C
    # The law's bias, independent of the package: a property of the fitted rows.
    ideal = _zero_of_line(x, jumps ** 2)
    assert abs((ideal - CS_C) / step - bias_per_step) < 1e-4
    corners = [_zero_of_line(x, (jumps + (np.array(s) * 2 - 1) * d_jump) ** 2)
               for s in np.ndindex(2, 2, 2)]
    assert np.all(np.isfinite(corners))
    assert min(corners) <= cp["C_s"] <= max(corners), (cp["C_s"], min(corners), max(corners))
    # The grid's share (0.47, 0.55, 2.3 for the three beta) is small against d = 20.
    assert max(corners) - min(corners) < 0.15 * step
    # C_b,c and (H/R)_c: exact lines in C_s, at the estimate, within the fit's weights.
    weights = 1 / 3 + (cp["C_s"] - x.mean()) * (x - x.mean()) / np.sum((x - x.mean()) ** 2)
    band_cb = np.sum(np.abs(weights) * [b[1] for b in bands])
    band_h = np.sum(np.abs(weights) * [b[3] for b in bands])
    assert abs(cp["C_b"] - _toy_cb_star(cp["C_s"])) <= band_cb
    assert abs(cp["H_over_R"] - _h_over_r_background(_toy_cb_star(cp["C_s"]))) <= band_h
    bias = cp["C_s"] - CS_C
    if beta == 0.5:
        # Mean field: unbiased up to the grid (the corners' range holds 210).
        assert min(corners) <= CS_C <= max(corners)
    else:
        # Not mean field: biased by the law, outside the grid's share and far
        # outside the reported standard error.
        assert not min(corners) <= CS_C <= max(corners)
        assert np.isfinite(cp["C_s_std"]) and abs(bias) > 3 * cp["C_s_std"]
    if beta == 1 / 3:
        assert cp["C_s"] < cp["bracket"][0]  # below a row the analysis finds continuous
