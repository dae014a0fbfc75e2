"""Make tests/data/optim_before_iterates.npz: what the solver before the
per-iteration overhead was cut (the frozen copy benchmarks/optim_before.py)
returns on the problems of tests/test_solve.py::test_minimise_same_iterates_as_before.

    python tests/data/make_optim_before_iterates.py

Not a test: this is how the stored fixture was made (once, at commit 8473dbd,
with that commit's package; rerunning it with a package whose energy is
unchanged writes the same numbers). The test compares the current solver with
the stored results instead of importing the frozen copy.

Problems: the shell ``icosphere(3, 0.75)`` (92 beads) at (C_s, C_b) = (150, 2),
paper's scene, started from ``initial_positions(mesh, 0)``; for each solver
("lbfgs", "cg") two runs of ``optim_before.minimise``: 60 iterations at
tol = 1e-300 (fixed iteration count) and up to 20000 iterations at tol = 1e-8.

Stored (``np.savez``, no pickle): ``x0`` (the flat start), and for each run
``{solver}_{max_iterations}_{field}`` with field in x, value, status,
iterations, n_evals, max_grad.
"""

import importlib.util
import os
import sys

import jax

jax.config.update("jax_enable_x64", True)

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", ".."))
sys.path.insert(0, ROOT)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import adhesive_shell as a  # noqa: E402
from adhesive_shell import solve  # noqa: E402
from adhesive_shell.optim import SolverConfig  # noqa: E402

OUT = os.path.join(HERE, "optim_before_iterates.npz")
CASES = ((60, 1e-300), (20000, 1e-8))
SOLVERS = ("lbfgs", "cg")


def frozen_solver():
    """benchmarks/optim_before.py, imported by its path."""
    path = os.path.join(ROOT, "benchmarks", "optim_before.py")
    spec = importlib.util.spec_from_file_location("optim_before", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main():
    optim_before = frozen_solver()
    mesh = a.icosphere(3, 0.75)
    flat = solve._flat_value_and_grad(mesh, a.PAPER_SCENE)
    p = a.Params.create(C_s=150.0, C_b=2.0)

    def vg(x):  # the frozen solver's callback form: x alone
        return flat(x, p)
    x0 = jnp.asarray(solve.initial_positions(mesh, 0)).reshape(-1)
    out = dict(x0=np.asarray(x0))
    for solver in SOLVERS:
        for iterations, tol in CASES:
            config = SolverConfig(solver=solver, tol=tol, max_iterations=iterations)
            old = jax.jit(lambda x: optim_before.minimise(vg, x, config))(x0)
            key = f"{solver}_{iterations}"
            out.update({f"{key}_x": np.asarray(old.x), f"{key}_value": np.asarray(old.value),
                        f"{key}_status": np.asarray(int(old.status)),
                        f"{key}_iterations": np.asarray(int(old.iterations)),
                        f"{key}_n_evals": np.asarray(int(old.n_evals)),
                        f"{key}_max_grad": np.asarray(old.max_grad)})
            print(key, int(old.status), int(old.iterations), int(old.n_evals), float(old.value))
    np.savez(OUT, **out)
    print("wrote", OUT)


if __name__ == "__main__":
    main()
