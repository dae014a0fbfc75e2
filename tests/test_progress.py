"""Progress reporting of long computations (adhesive_shell.progress)."""

import io

import numpy as np
import pytest

import adhesive_shell as a
from adhesive_shell.progress import Progress, resolve_progress


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_progress_writes_lines_to_a_file_and_rewrites_in_place_on_a_terminal():
    log = io.StringIO()
    bar = Progress(4, "sweep", stream=log, width=8)
    bar(1, message="row 1")
    bar(4, message="row 4")
    lines = log.getvalue().splitlines()
    assert len(lines) == 2 and "\r" not in log.getvalue()
    assert lines[0].startswith("sweep [##......] 1/4") and lines[0].endswith("row 1")
    assert "s left" in lines[0] and "[########] 4/4" in lines[1] and "left" not in lines[1]
    tty = _Terminal()
    bar = Progress(2, "fit", stream=tty, width=4)
    bar(1, message="a much longer first message")
    bar(2, message="b")
    text = tty.getvalue()
    assert text.count("\r") == 2 and text.endswith("\n") and text.count("\n") == 1
    last = text.split("\r")[-1]
    assert "2/2" in last and len(last.rstrip("\n")) >= len(text.split("\r")[1])  # old text blanked


def test_resolve_progress_switch():
    assert isinstance(resolve_progress(True, 1), Progress)
    assert isinstance(resolve_progress(None, 3), Progress)
    assert not isinstance(resolve_progress(None, 1), Progress)
    assert not isinstance(resolve_progress(False, 5), Progress)
    f = print
    assert resolve_progress(f, 2) is f
    with pytest.raises(ValueError, match="progress='yes'"):
        resolve_progress("yes", 2)


def test_phase_diagram_prints_progress_only_when_asked(capsys):
    mesh = a.icosphere(2, 0.75)
    a.phase_diagram([100.0, 300.0], [4.0], "fresh", mesh=mesh, progress=True)
    err = capsys.readouterr().err
    assert "phase diagram" in err and "2/2" in err and "C_s=300 done, converged: fresh 1/1" in err
    a.phase_diagram([100.0, 300.0], [4.0], "fresh", mesh=mesh, progress=False)
    assert capsys.readouterr().err == ""
    with pytest.raises(ValueError, match="progress"):
        a.phase_diagram([100.0], [2.0], "fresh", mesh=mesh, progress=3)


def test_fit_reports_each_start(monkeypatch):
    """The reporting around the starts (the Levenberg-Marquardt run itself is
    replaced: its numbers are tested in test_fit.py)."""
    import importlib

    fit_module = importlib.import_module("adhesive_shell.fitting")

    def fake_start(q0, *args, **kwargs):
        return dict(q=np.asarray(q0) + np.log(2.0), x=None, loss=np.inf, history=[],
                    converged=False, status=1, message="fake", n_res=0)

    monkeypatch.setattr(fit_module, "_fit_start", fake_start)
    seen = []
    fit_module.fit({"H_over_R": 0.1}, a.icosphere(2, 0.75), starts=[(100.0, 2.0), (300.0, 5.0)],
                   progress=lambda d, t, m: seen.append((d, t, m)))
    assert [d for d, _, _ in seen] == [0, 1, 1, 2] and {t for _, t, _ in seen} == {2}
    assert seen[0][2] == "start (100, 2)" and seen[1][2].startswith("start (100, 2) -> (200, 4)")
