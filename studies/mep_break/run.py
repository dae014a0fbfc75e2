"""Are the index-2 transition states of the continued bands (C_s = 300,
C_b = 4.5 ... 4.8) lowered by pushing the band off its second negative mode?

    python studies/mep_break/run.py     # writes studies/mep_break/report.md
    python studies/mep_break/run.py --amp 0.05 --cb 4.8 4.6 --out report_amp005

Run time: 1177 s for the four C_b of the default run, 455 s for the
``--amp 0.05`` run (report.md, report_amp005.md; 2 shared cores).

studies/mep_continuation/run.py's bands at C_b = 4.8 ... 4.5 converged, but
their climbing image has two negative Hessian eigenvalues: the band sits on a
ridge of the energy, and a lower path breaks its symmetry along the second
mode v2. Here, for each such band (read from its cache, so run
studies/mep_continuation/run.py first), the interior images are displaced by
``+-amp * exp(-((i - ci) / 3)^2) * v2 / max|v2|`` (ci the climbing image, amp
= 0.15 sigma, both signs) and the band is relaxed again with the same
settings (preconditioned FIRE, 24 images, springs 1-10, tol 3e-3). Reported:
the barriers and the two lowest eigenvalues at the new climbing image, for
each sign, against the unbroken band. Bands cached in
studies/.cache/mep/ (not in git); the markdown is rewritten
after each band.

Why 0.15 sigma: the second eigenvalue is small (-0.0013 ... -0.03), so at a
push of 0.02 sigma its restoring force (~|lambda_2| 0.02) lies far below the
band's tol of 3e-3 and the band does not need to move: a first run with 0.02
at C_b = 4.8 came back to the same state (barrier 0.8276 against 0.8277).
"""

import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import numpy as np
from common import MEP_CS as CS  # noqa: E402
from common import MEP_DEEP as DEEP  # noqa: E402
from common import continuation_path as cache_path  # noqa: E402
from common import hr  # noqa: E402
from common import run_continued as run  # noqa: E402

import adhesive_shell as a
from adhesive_shell.stability import lowest_modes

CBS = ((4.8, "4.9"), (4.7, "4.8"), (4.6, "4.7"), (4.5, "4.6"))
AMP = 0.15
SETTINGS = dict(DEEP, n_images=24, max_iterations=15000, precondition="laplacian")
HERE = os.path.dirname(os.path.abspath(__file__))


def main():
    import argparse
    ap = argparse.ArgumentParser()
    ap.add_argument("--amp", type=float, default=AMP, help="push at the climbing image (sigma)")
    ap.add_argument("--cb", type=float, nargs="+", default=[c for c, _ in CBS])
    ap.add_argument("--out", default="report", help="name of the .md (in studies/mep_break/)")
    args = ap.parse_args()
    amp = args.amp
    cbs = [(c, s) for c, s in CBS if c in args.cb]
    mesh = a.icosphere(9, 0.75)
    log = lambda s: print(s, flush=True)  # noqa: E731
    t0 = time.perf_counter()
    rows = []
    head = ["# Index-2 transition states pushed off their second mode", "",
            "Question: are the index-2 transition states of the continued bands (C_s = 300, "
            "C_b = 4.5 ... 4.8) lowered by pushing the band off its second negative mode?", "",
            f"Command: `python studies/mep_break/run.py --amp {amp:g} --cb "
            f"{' '.join(f'{c:g}' for c, _ in cbs)} --out {args.out}` (method in its docstring). "
            f"C_s = 300, N = 812; amp = {amp:g} sigma at the climbing image. Barriers in eps, eigenvalues "
            "eps/sigma^2 (the two lowest at the climbing image, zero modes removed).", "",
            "| C_b | band | forward | backward | H/R ts | ts eigenvalues | converged | steps |",
            "|---|---|---|---|---|---|---|---|"]

    def fmt(cb, name, b):
        e = b["energies"]
        top = b["climbing"] if b["climbing"] >= 0 else int(np.argmax(e[1:-1]) + 1)
        w = b["saddle_eigenvalues"]
        return (f"| {cb:g} | {name} | {e[top] - e[0]:.4f} | {e[top] - e[-1]:.4f} | "
                f"{hr(b['images'][top], mesh):.4f} | {w[0]:.3g}, {w[1]:.3g} | "
                f"{'yes' if b['converged'] else 'NO'} | {b['iterations']} |")

    for cb, source in cbs:
        if not os.path.exists(cache_path(cb, SETTINGS, source)):
            raise SystemExit(f"no cached continued band at C_b={cb}: run "
                             "studies/mep_continuation/run.py first")
        base, _ = run(cb, mesh, None, None, None, source, SETTINGS, log)
        rows.append(fmt(cb, f"continued from {source}", base))
        ci = int(base["climbing"])
        modes = lowest_modes(a.Params.create(CS, cb), mesh, base["images"][ci], k=2)
        v2 = np.asarray(modes.eigenvectors[1])
        v2 = v2 / np.max(np.abs(v2))
        images = base["images"]
        i = np.arange(len(images))
        bump = np.exp(-(((i - ci) / 3.0) ** 2))[:, None, None]
        for sign in (1, -1):
            pushed = images + sign * amp * bump * v2[None]
            pushed[0], pushed[-1] = images[0], images[-1]
            b, _ = run(cb, mesh, images[0], images[-1], pushed[1:-1],
                       f"{source}, pushed {sign * amp:+g} along v2", SETTINGS, log)
            rows.append(fmt(cb, f"pushed {'+' if sign > 0 else '-'}{amp:g} along v2", b))
            common.write_markdown(os.path.join(HERE, args.out + ".md"), head + rows + [
                "", f"Total wall time: {time.perf_counter() - t0:.0f} s (cached bands count 0)."])


if __name__ == "__main__":
    main()
