"""Do the measured shapes follow the paper's scaling laws, eqs. (6) and (7)?

    python studies/scaling/run.py        # writes report.md, scaling.json and scaling.png

Run time: 412 s for the grid (report.md, first run, 2 shared cores); reruns
load the chunks cached in studies/.cache/scaling.

Paper's mesh (N = 812, R = 0.75, L0 = 0.1001). Grid C_s = 100 ... 1600 (factor
2), C_b = 1.5 ... 50 (about a factor 1.5); both the "down" continuation (the
disc branch) and fresh starts ("fresh"), float64, tol 1e-6. Every converged
relaxed state is classified (observables.classify) and measured:

* class (b), disc: contact size ``d = sqrt(S / pi)`` from the contact area S
  (observables.contact), against ``x_d = (C_b L0^2 / C_s)^(1/4) R^(1/2)``;
  eq. (6) says d ~ x_d. Because the attraction reaches the whole shell, the
  contact patch (beads below the well minimum) of even an undeformed sphere
  is large, so ``d`` is also measured as the size of the *deformed* region,
  which is what the paper's argument balances: ``d_rim``, the radius
  ``bending_strip`` gives for the disc state (the weighted mean radius of the
  excess bending energy, which sits at the rim of the flattened disc).
* class (c), ring: bending-strip width ``w`` and radius ``r``
  (observables.bending_strip: weighted mean radius and sqrt(12) times the
  weighted radial spread of the excess hinge bending energy), against
  ``x_d`` and ``x_r = (H R)^(1/2)``; eq. (7)'s derivation says w ~ x_d and
  r ~ x_r. A point that is class (c) in both protocols is counted once (the
  lower E_tot). Polygons (class d) have no circular strip and are left out.

Exponents: least-squares slopes of log y against log x with their standard
errors (from the residual variance), to compare with the predicted 1.
"""

import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import numpy as np
from common import SCALING_CACHE  # noqa: E402
from common import SCALING_CB as CB  # noqa: E402
from common import SCALING_CS as CS  # noqa: E402

import adhesive_shell as a
from adhesive_shell.observables import bending_strip, contact, indentation
from adhesive_shell.sweep import phase_diagrams

HERE = os.path.dirname(os.path.abspath(__file__))


def log_fit(x, y):
    """Slope, intercept of log y = s log x + c, and the slope's standard error."""
    lx, ly = np.log(np.asarray(x)), np.log(np.asarray(y))
    if len(lx) < 3:
        return float("nan"), float("nan"), float("nan")
    (s, c), cov = np.polyfit(lx, ly, 1, cov=True)
    return float(s), float(c), float(np.sqrt(cov[0, 0]))


def measure():
    mesh = a.icosphere(9, 0.75)
    R, L0 = float(mesh.radius), mesh.mean_spring_length
    t0 = time.perf_counter()
    runs = phase_diagrams(CS, CB, ("down", "fresh"), mesh=mesh, keep_positions=True,
                          out_dir=SCALING_CACHE)
    seconds = time.perf_counter() - t0
    discs, rings = {}, {}
    for name, pd in runs.items():
        for i, cs in enumerate(CS):
            for j, cb in enumerate(CB):
                if not pd["converged"][i, j]:
                    continue
                x = pd.positions[i, j]
                cls = str(pd["shape_class"][i, j])
                rec = dict(C_s=cs, C_b=cb, protocol=name, E_tot=float(pd["E_tot"][i, j]),
                           x_d=(cb * L0 ** 2 / cs) ** 0.25 * R ** 0.5,
                           H=float(indentation(x, R, mesh.rest_height)) * R)
                key = (cs, cb)
                if cls == "b":
                    rec["d"] = float(np.sqrt(contact(x, mesh)["area"] / np.pi))
                    rec["d_rim"] = bending_strip(x, mesh)[0]
                    store = discs
                elif cls == "c":
                    rec["r"], rec["w"] = bending_strip(x, mesh)
                    rec["x_r"] = (rec["H"] * R) ** 0.5
                    store = rings
                else:
                    continue
                if key not in store or rec["E_tot"] < store[key]["E_tot"]:
                    store[key] = rec
    return list(discs.values()), list(rings.values()), seconds


def main():
    discs, rings, seconds = measure()
    fits = {
        "d vs (C_b L0^2/C_s)^(1/4) R^(1/2) [class b]": log_fit([p["x_d"] for p in discs],
                                                              [p["d"] for p in discs]),
        "d_rim vs (C_b L0^2/C_s)^(1/4) R^(1/2) [class b]": log_fit([p["x_d"] for p in discs],
                                                                  [p["d_rim"] for p in discs]),
        "w vs (C_b L0^2/C_s)^(1/4) R^(1/2) [class c]": log_fit([p["x_d"] for p in rings],
                                                              [p["w"] for p in rings]),
        "r vs (H R)^(1/2) [class c]": log_fit([p["x_r"] for p in rings],
                                              [p["r"] for p in rings]),
    }
    with open(os.path.join(HERE, "scaling.json"), "w") as f:
        json.dump(dict(discs=discs, rings=rings, fits=fits), f, indent=1)
    lines = ["# Scaling laws of the paper, eqs. (6) and (7)", "",
             "Question: do the measured shapes follow the paper's scaling laws, eqs. (6) and "
             "(7)?", "",
             "Command: `python studies/scaling/run.py` (definitions in its docstring). "
             f"N = 812, C_s = {', '.join(f'{c:g}' for c in CS)}, C_b = "
             f"{', '.join(f'{c:g}' for c in CB)}, protocols down and fresh, float64; "
             f"{len(discs)} disc (b) and {len(rings)} ring (c) states. Computing the grid took 412 s "
             "on 2 shared cores (first run; reruns load the chunks cached in studies/.cache/scaling)", "",
             "| law | points | fitted exponent | std. error | predicted | prefactor e^c |",
             "|---|---|---|---|---|---|"]
    for (name, (s, c, se)), n in zip(fits.items(), (len(discs), len(discs), len(rings), len(rings))):
        lines.append(f"| {name} | {n} | {s:.3f} | {se:.3f} | 1 | {np.exp(c):.3g} |")
    lines += ["", "Disc states (b):", "", "| C_s | C_b | protocol | x_d | d | d_rim | H/R |",
              "|---|---|---|---|---|---|---|"]
    R = 0.75
    for p in sorted(discs, key=lambda p: (p["C_s"], p["C_b"])):
        lines.append(f"| {p['C_s']:g} | {p['C_b']:g} | {p['protocol']} | {p['x_d']:.4f} | "
                     f"{p['d']:.4f} | {p['d_rim']:.4f} | {p['H'] / R:.4f} |")
    lines += ["", "Ring states (c):", "", "| C_s | C_b | protocol | x_d | w | x_r | r | H/R |",
              "|---|---|---|---|---|---|---|---|"]
    for p in sorted(rings, key=lambda p: (p["C_s"], p["C_b"])):
        lines.append(f"| {p['C_s']:g} | {p['C_b']:g} | {p['protocol']} | {p['x_d']:.4f} | "
                     f"{p['w']:.4f} | {p['x_r']:.4f} | {p['r']:.4f} | {p['H'] / R:.4f} |")
    lines += ["", "![scaling](scaling.png)"]
    common.write_markdown(os.path.join(HERE, "report.md"), lines)
    plot(discs, rings, fits)


def plot(discs, rings, fits):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FormatStrFormatter, LogLocator, NullFormatter
    fig, axes = plt.subplots(1, 4, figsize=(17, 4), layout="constrained")
    xd = r"$(C_b L_0^2/C_s)^{1/4} R^{1/2}$"
    panels = ((discs, "x_d", "d", xd, "d (class b)"),
              (discs, "x_d", "d_rim", xd, "d_rim (class b)"),
              (rings, "x_d", "w", xd, "w (class c)"),
              (rings, "x_r", "r", r"$(H R)^{1/2}$", "r (class c)"))
    for ax, (pts, xk, yk, xl, yl), (name, (s, c, se)) in zip(axes, panels, fits.items()):
        x = np.array([p[xk] for p in pts])
        y = np.array([p[yk] for p in pts])
        cs = np.array([p["C_s"] for p in pts])
        sc = ax.scatter(x, y, c=np.log10(cs), cmap="viridis", s=18)
        if len(x) >= 3 and np.isfinite(s):
            xx = np.geomspace(x.min(), x.max(), 20)
            ax.plot(xx, np.exp(c) * xx ** s, "k-", lw=1, label=f"slope {s:.2f} ± {se:.2f}")
            ax.plot(xx, np.exp(np.mean(np.log(y) - np.log(x))) * xx, "r--", lw=1,
                    label="slope 1 (paper)")
            ax.legend(fontsize=8)
        ax.set(xscale="log", yscale="log", xlabel=xl, ylabel=yl)
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
            axis.set_major_formatter(FormatStrFormatter("%.2g"))
            axis.set_minor_formatter(NullFormatter())
    fig.colorbar(sc, ax=axes, label="log10 C_s")
    path = os.path.join(HERE, "scaling.png")
    fig.savefig(path, dpi=120)
    print("wrote", path)


if __name__ == "__main__":
    main()
