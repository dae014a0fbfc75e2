"""The command line: outputs, file format, clean errors."""

import os
import subprocess
import sys

import numpy as np
import pytest

from adhesive_shell import archive, cli


def test_relax_writes_documented_files(tmp_path):
    out = tmp_path / "run"
    rc = cli.main(["relax", "--cs", "150", "--cb", "9", "--nu", "3", "--color", "E_b",
                   "--out", str(out)])
    assert rc in (0, 1)
    for name in ("shell.npz", "side.png", "bottom.png", "view3d.png", "observables.json"):
        assert (out / name).stat().st_size > 0
    data = archive.load_shell(out / "shell.npz")
    required = ["positions", "rest_positions", "faces", "C_s", "C_b", "eps", "sigma", "E_s",
                "E_b", "W", "E_tot", "Delta", "H_over_R", "shape_class", "converged",
                "iterations", "max_grad"]
    assert not [k for k in required if k not in data]
    assert data["positions"].shape == (92, 3) and data["faces"].shape == (180, 3)
    assert data["C_s"] == 150.0 and data["C_b"] == 9.0 and data["nu"] == 3
    assert data["converged"] == (rc == 0)
    np.testing.assert_allclose(data["E_tot"], data["E_s"] + data["E_b"] + data["W"], rtol=1e-12)
    assert data["shape_class"] in "abcd"


@pytest.mark.parametrize("args, text", [
    (["--cs", "-1", "--cb", "2"], "C_s"),
    (["--cs", "150", "--cb", "nan"], "C_b"),
    (["--cs", "150", "--cb", "2", "--nu", "0"], "nu"),
    (["--cs", "150", "--cb", "2", "--eps", "-3"], "eps"),
    (["--cs", "150", "--cb", "2", "--tol", "0"], "tol"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, text):
    env = dict(os.environ, PYTHONPATH=os.path.dirname(os.path.dirname(__file__)))
    proc = subprocess.run([sys.executable, "-m", "adhesive_shell.cli", "relax", *args,
                           "--out", str(tmp_path / "x")], capture_output=True, text=True,
                          env=env, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and text in lines[0], proc.stderr
    assert not (tmp_path / "x" / "shell.npz").exists()


def test_figure4_writes_branches_and_transition(tmp_path):
    import json

    out = tmp_path / "f4"
    rc = cli.main(["figure4", "--nu", "2", "--cb", "2:6:2", "--out", str(out)])
    assert (out / "figure4.png").stat().st_size > 0
    record = json.loads((out / "figure4.json").read_text())
    assert record["C_b"] == [2.0, 4.0, 6.0]
    for branch in ("down", "up"):
        assert len(record[f"{branch}_E_tot"]) == 3
    t = record["transition"]
    assert set(t) >= {"discontinuous", "coexistence", "cb_star", "jumps", "reason"}
    assert (t["cb_star"] is None) == (t["reason"] is not None)
    assert rc == (0 if all(record["down_converged"] + record["up_converged"]) else 1)
