"""The committed outputs in docs/results/ are what the current code computes.

`adhesive-shell reproduce --out docs/results` wrote them; the docs page "Reproducing the paper"
and the README include them. Figure 2 (about 20 s) is recomputed here, through the same command
`make demo` runs, and compared with the committed copy: the same minima (classes, ridges, energies
to round-off), so a change to the solver that moves a result fails here until the committed
outputs are regenerated. The tables are pure functions of the committed JSON and are compared
exactly. (Figures 3-5 come from the 5-minute full study; they are not recomputed here.)
"""

import json
import pathlib

import numpy as np
import pytest

from adhesive_shell import cli, paper

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
COMMITTED = json.loads((RESULTS / "figure2.json").read_text())


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    out = tmp_path_factory.mktemp("figure2")
    assert cli.main(["figure2", "--out", str(out)]) == 0  # every panel converged
    return out, json.loads((out / "figure2.json").read_text())


def test_figure2_panels_are_the_committed_minima(fresh):
    _, records = fresh
    assert [(r["label"], r["orientation"]) for r in records] == \
        [(r["label"], r["orientation"]) for r in COMMITTED]
    for new, old in zip(records, COMMITTED):
        label = new["label"]
        for key in ("shape_class", "ridges", "contact_shape", "paper_class", "converged",
                    "n_contact", "C_s", "C_b"):
            assert new[key] == old[key], (label, key, new[key], old[key])
        # The same minimum: E_tot to round-off of a tol-1e-6 relaxation, the shape to 1e-5.
        assert new["E_tot"] == pytest.approx(old["E_tot"], rel=1e-9, abs=1e-9), label
        for key in ("E_s", "E_b", "W"):
            assert new[key] == pytest.approx(old[key], rel=1e-5, abs=1e-6), (label, key)
        assert new["H_over_R"] == pytest.approx(old["H_over_R"], rel=1e-5), label
        assert new["Delta"] == pytest.approx(old["Delta"], rel=1e-4, abs=1e-10), label
        assert new["max_grad"] <= 1e-6, label
        # Iteration counts are the committed table's; on the machine that wrote them they are
        # equal, elsewhere round-off may move them a little, not by a quarter.
        assert abs(new["iterations"] - old["iterations"]) <= 0.25 * old["iterations"], label


def test_figure2_table_is_generated_from_the_json(fresh):
    out, records = fresh
    assert (out / "figure2.md").read_text() == paper.figure2_table(records)
    assert (RESULTS / "figure2.md").read_text() == paper.figure2_table(COMMITTED)


def test_summary_and_table_agree_with_figure2_and_each_other():
    summary = json.loads((RESULTS / "summary.json").read_text())
    face = {r["label"]: r for r in COMMITTED}
    for label, cls in summary["figure2_classes"].items():
        r = face[label]
        expected = r["shape_class"] + (f" ({r['ridges']} ridges)" if r["shape_class"] == "d" else "")
        assert cls == expected, (label, cls, expected)
    assert (RESULTS / "table.md").read_text().strip() == paper.markdown_table(summary).strip()


def test_docs_include_the_generated_tables():
    page = (ROOT / "docs" / "paper.md").read_text()
    assert '--8<-- "docs/results/figure2.md"' in page
    assert '--8<-- "docs/results/table.md"' in page
    readme = (ROOT / "README.md").read_text()
    table = (RESULTS / "table.md").read_text().strip()
    assert table in readme
    assert np.isfinite([r["E_tot"] for r in COMMITTED]).all()
