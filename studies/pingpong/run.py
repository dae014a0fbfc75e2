"""What are the force-indentation curves of the shell between floor and plate
(cap inversion, force drop, small-indentation stiffness against Reissner's)?

    python studies/pingpong/run.py        # writes report.md, pingpong.json and pingpong.png

Run time: 83 s for the three compressions (report.md, 2 shared cores).

Paper's mesh (N = 812, R = 0.75, L0 = 0.1001); walls of range 0.1 sigma
(``compress`` defaults); 80 plate steps up to a travel of 0.6 R, each relaxed
from the previous one (float64, tol 1e-6). For each (C_s, C_b): the cap
inversion (flat contact -> ring) and the first force drop, as H/h (total
indentation) and per contact (H/2h), to compare with the experiment's
H = 2.4 h; and the small-indentation stiffness against Reissner's
k_R = 4 sqrt(C_s C_b) / (L0 R) (definitions: adhesive_shell/compress.py).
"""

import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import common  # noqa: E402  (float64, the package on sys.path, shared helpers)
import numpy as np

import adhesive_shell as a
from adhesive_shell.compress import compress

POINTS = ((1000.0, 20.0), (1000.0, 50.0), (2000.0, 20.0))
HERE = os.path.dirname(os.path.abspath(__file__))
STEPS, MAX_INDENTATION = 80, 0.6


def main():
    mesh = a.icosphere(9, 0.75)
    results = []
    for cs, cb in POINTS:
        t0 = time.perf_counter()
        c = compress(cs, cb, mesh, steps=STEPS, max_indentation=MAX_INDENTATION)
        results.append((c, time.perf_counter() - t0))
        print(cs, cb, c.inversion, c.buckling, c.linear_stiffness, flush=True)
    with open(os.path.join(HERE, "pingpong.json"), "w") as f:
        json.dump([c.to_dict() for c, _ in results], f, indent=1)
    lines = ["# The ping-pong ball between floor and plate", "",
             "Question: what are the force-indentation curves of the shell between floor and "
             "plate (cap inversion, force drop, stiffness against Reissner's)?", "",
             f"Command: `python studies/pingpong/run.py`. N = 812, {STEPS} plate steps to a "
             f"travel of {MAX_INDENTATION} R, walls of range 0.1 sigma, float64, tol 1e-6. "
             "H = the height the shell lost (total, both contacts); h = sqrt(8 C_b L0^2 / C_s). "
             "Experiment (Pauchard and Rica, one contact): buckling at H = 2.4 h.", "",
             "| C_s | C_b | h/R | inversion H/h (per contact) | force drop H/h (per contact) "
             "| k / k_R (steps with H < 2h) | converged | wall s |", "|---|---|---|---|---|---|---|---|"]
    for c, sec in results:
        inv, b, lin = c.inversion, c.buckling, c.linear_stiffness
        fmt = (lambda e: "none" if e is None else
               f"{e['H_over_h']:.2f} ({e['H_per_contact_over_h']:.2f})")
        lines.append(f"| {c.C_s:g} | {c.C_b:g} | {c.thickness_h / c.radius:.4f} | {fmt(inv)} | "
                     f"{fmt(b)} | {lin['ratio']:.3f} ± {lin['k_std'] / lin['k_reissner']:.3f} ({lin['points']}) | "
                     f"{int(c.converged.sum())}/{len(c.force)} | {sec:.0f} |")
    lines += ["", "![force-indentation](pingpong.png)"]
    common.write_markdown(os.path.join(HERE, "report.md"), lines)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for c, _ in results:
        lab = f"C_s={c.C_s:g}, C_b={c.C_b:g}"
        k_R = c.linear_stiffness["k_reissner"]
        ax[0].plot(c.indentation / c.thickness_h, c.force / (k_R * c.thickness_h), "o-", ms=2,
                   label=lab)
        ax[1].plot(c.indentation / c.thickness_h, np.maximum(c.top_lift, c.bottom_lift)
                   / c.mean_spring_length, "o-", ms=2, label=lab)
    x = np.linspace(0, 3, 10)
    ax[0].plot(x, x, "k--", lw=1, label="Reissner F = k_R H")
    for axis in ax:
        axis.axvline(4.8, color="grey", lw=0.8, ls=":", label="2 x 2.4 (experiment, two contacts)")
        axis.legend(fontsize=7)
    ax[0].set(xlabel="H / h", ylabel="F / (k_R h)")
    ax[1].set(xlabel="H / h", ylabel="cap inversion depth / L0")
    fig.tight_layout()
    path = os.path.join(HERE, "pingpong.png")
    fig.savefig(path, dpi=120)
    print("wrote", path)


if __name__ == "__main__":
    main()
