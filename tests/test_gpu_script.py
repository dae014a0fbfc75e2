"""benchmarks/gpu.py, the prepared device benchmark, run on the CPU in its small
setting (``--small``): it exits 0, its energy check agrees, every timing is
there with every point converged, its outputs go where it is told and the
repository's own benchmarks/results/ is left alone."""

import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join("benchmarks", "gpu.py")
REPO_RESULTS = os.path.join(ROOT, "benchmarks", "results")


def _snapshot():
    """The repository's benchmarks/results/gpu.json ((bytes, mtime_ns), None if
    absent) and the "GPU" section of its RESULTS.md (None if absent)."""
    out = {}
    path = os.path.join(REPO_RESULTS, "gpu.json")
    out["gpu.json"] = ((open(path, "rb").read(), os.stat(path).st_mtime_ns)
                       if os.path.exists(path) else None)
    path = os.path.join(REPO_RESULTS, "RESULTS.md")
    text = open(path).read() if os.path.exists(path) else ""
    out["GPU section"] = _section(text) if "\n## GPU\n" in text else None
    return out


def _run(*argv, timeout=600):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, SCRIPT, *argv], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _section(text, heading="## GPU"):
    assert heading + "\n" in text, text
    body = text.split(heading + "\n", 1)[1]
    return body.split("\n## ", 1)[0]


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("gpu")
    before = _snapshot()
    argv = ("--small", "--out", str(out), "--results", str(out / "RESULTS.md"))
    proc = _run(*argv)
    return out, argv, proc, before, _snapshot()


def test_small_run_exits_zero(small_run):
    _, _, proc, _, _ = small_run
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]
    assert "status: finished" in proc.stdout


def test_energy_check_agrees_with_cpu_and_numpy(small_run):
    out, _, _, _, _ = small_run
    record = json.loads((out / "gpu.json").read_text())
    e = record["energy"]
    assert e["N"] == 812 and e["configurations"] == 3 and len(e["rows"]) == 9
    assert e["computed_on"] == ["cpu:0"]
    for name in ("device_vs_cpu_energy", "device_vs_cpu_grad", "device_vs_numpy_energy",
                 "device_vs_numpy_grad", "cpu_vs_numpy_energy", "cpu_vs_numpy_grad"):
        value = e["max"][name]
        assert isinstance(value, float) and 0 <= value <= 1e-12, (name, value)
    # The NumPy model is independent: its energies differ from the package's
    # in the last digits, not by nothing, and every row was compared.
    assert e["max"]["device_vs_numpy_energy"] > 0
    assert all(abs(r["E_device"] - r["E_numpy"]) <= 1e-10 * abs(r["E_numpy"]) for r in e["rows"])
    assert e["passed"] is True and e["failures"] == []


def test_every_timing_is_there_with_every_point_converged(small_run):
    out, _, _, _, _ = small_run
    record = json.loads((out / "gpu.json").read_text())
    assert record["settings"]["small"] is True and record["settings"]["N"] == 162
    assert record["device"]["device_kind"] == "cpu" and record["device"]["platform"] == "cpu"
    assert record["status"] == "finished" and record["errors"] == []
    tols = {"float64": 1e-6, "float32": 1e-2}
    for dt, tol in tols.items():
        r = record["relax"][dt]
        assert r["tol"] == tol and r["N"] == 162
        assert r["wall_s"] > 0 and r["first_call_s"] > r["wall_s"] and r["compile_s"] > 0
        assert r["converged"] == r["points"] == 1 and r["iterations"] > 0
        g = record["grid"][dt]
        assert g["shape"] == [2, 2] and g["points"] == 4 and g["tol"] == tol
        assert g["wall_s"] > 0 and g["first_call_s"] > 0
        assert g["converged"] == 4 and g["relaxations"] >= 4 and g["relaxations_per_s"] > 0
        b = record["branches"][dt]
        assert b["shape"] == [2, 4] and b["points"] == 8 and b["tol"] == tol
        assert b["wall_s"] > 0 and b["compile_run_s"] > 0
        assert b["converged_down"] == b["converged_up"] == 8
        assert b["relaxations"] >= 3 * 8 + 2 * 2 and b["relaxations_per_s"] > 0


def test_section_names_the_device_and_the_command(small_run):
    out, argv, proc, _, _ = small_run
    section = _section((out / "RESULTS.md").read_text())
    command = "python benchmarks/gpu.py " + " ".join(argv)
    assert f"Command: `{command}` on cpu (platform cpu" in section
    assert "**passed**" in section and "finished" in section
    rows = [line for line in section.splitlines() if line.startswith("| ")
            and not line.startswith("| measurement")]
    assert len(rows) == 6, section          # 3 measurements x 2 dtypes
    assert sum("float32" in line for line in rows) == 3
    # Everything is printed too (on the device machine only stdout comes back).
    assert "device: cpu (platform cpu" in proc.stdout and command in proc.stdout


def test_repository_results_untouched(small_run):
    out, _, proc, before, after = small_run
    # Every file the script wrote is under --out; the repository's gpu.json
    # and the GPU section of its RESULTS.md are as they were. (Not the whole
    # RESULTS.md: other benchmarks write their own sections of it, and may do
    # so while this test runs.)
    wrote = [line.split(" ", 1)[1] for line in proc.stdout.splitlines()
             if line.startswith("wrote ")]
    assert wrote and all(os.path.dirname(w) == str(out) for w in wrote), wrote
    assert before == after


def test_bad_skip_names_are_refused(tmp_path):
    bad = _run("--small", "--skip", "nonsense", "--out", str(tmp_path / "bad"), timeout=300)
    assert bad.returncode == 2 and "unknown --skip" in bad.stderr
    assert not (tmp_path / "bad").exists()


_FAILING_CHECK = """
import sys
sys.path.insert(0, "benchmarks")
import gpu
gpu.TOL_NUMPY = 0.0   # no two independent float64 energies agree to 0
sys.exit(gpu.main(sys.argv[1:]))
"""


def test_failed_energy_check_is_loud_recorded_and_exits_nonzero(tmp_path):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-c", _FAILING_CHECK, "--small", "--skip",
                           "relax,grid,branches", "--out", str(tmp_path), "--results",
                           str(tmp_path / "R.md")], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 1, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "!!! ENERGY CHECK FAILED: device_vs_numpy_energy" in proc.stdout
    record = json.loads((tmp_path / "gpu.json").read_text())
    assert record["energy"]["passed"] is False and record["status"] == "FAILED: energy check"
    assert record["energy"]["max"]["device_vs_numpy_energy"] > 0   # measured, then judged
    assert "**FAILED**" in _section((tmp_path / "R.md").read_text())
    # --skip (given as "relax,grid,branches" above) records what it left out.
    for key in ("relax", "grid", "branches"):
        assert set(record[key]) == {"float64", "float32"}
        assert all(v == {"skipped": "skipped (--skip)"} for v in record[key].values())
    assert "skipped (--skip)" in _section((tmp_path / "R.md").read_text())
