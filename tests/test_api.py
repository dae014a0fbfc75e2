"""The public API is documented: every name in ``adhesive_shell.__all__`` has
its own docstring, every parameter of a public function is named in it, and
it says what the units or shapes are; ``help(adhesive_shell)`` lists them.
Every name in a public submodule's ``__all__`` exists and every class or
function there has a docstring of its own; ``adhesive_shell.optim`` meets the
top level's full standard."""

import inspect
import re

import pytest

import adhesive_shell as a

UNITS_OR_SHAPES = re.compile(r"\bsigma\b|\beps\b|units?\b|dimensionless|radians|degrees|"
                             r"\(\s*(\.\.\.|\*?[A-Za-z0-9]+)\s*(,\s*(\.\.\.|[A-Za-z0-9]+)\s*)*,?\s*\)")


def _own_doc(obj):
    doc = obj.__doc__ if (not inspect.isclass(obj) or "__doc__" in vars(obj)) else None
    if doc and inspect.isclass(obj) and re.match(rf"{obj.__name__}\(", doc):
        return None  # the signature a dataclass writes by itself
    return inspect.cleandoc(doc) if doc else None


PUBLIC = [(name, getattr(a, name)) for name in a.__all__]
CALLABLES = [(n, o) for n, o in PUBLIC if inspect.isfunction(o) or inspect.isclass(o)]


def test_all_names_exist_and_help_lists_them():
    text = a.__doc__
    missing = [n for n, _ in PUBLIC if n not in text]
    assert not missing, f"not mentioned in the package docstring (help(adhesive_shell)): {missing}"


@pytest.mark.parametrize("name, obj", CALLABLES, ids=[n for n, _ in CALLABLES])
def test_public_callable_is_documented(name, obj):
    doc = _own_doc(obj)
    assert doc and len(doc) > 40, f"{name} has no docstring of its own"
    assert UNITS_OR_SHAPES.search(doc) or name in _NO_QUANTITIES, \
        f"{name}'s docstring states neither units nor shapes"
    function = obj if inspect.isfunction(obj) else None
    if function is None:
        return
    params = [p for p in inspect.signature(function).parameters.values()
              if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    undocumented = [p.name for p in params if not re.search(rf"\b{p.name}\b", doc)]
    assert not undocumented, f"{name}: parameters not described in the docstring: {undocumented}"


#: Public callables that take and return no physical quantity (an enum of codes).
_NO_QUANTITIES = {"Status"}


def test_constants_are_documented():
    """A public constant is explained where it is defined: a ``#:`` comment
    above it, or a mention in its module's docstring."""
    import importlib
    import pkgutil

    sources = {m.name: inspect.getsource(importlib.import_module(f"adhesive_shell.{m.name}"))
               for m in pkgutil.iter_modules(a.__path__)}
    constants = [n for n, o in PUBLIC if not (inspect.isfunction(o) or inspect.isclass(o))
                 and not n.startswith("__")]
    assert constants
    for name in constants:
        ok = False
        for module, src in sources.items():
            lines = src.splitlines()
            for i, line in enumerate(lines):
                if re.match(rf"{name}\s*(:[^=]*)?=", line):
                    doc = importlib.import_module(f"adhesive_shell.{module}").__doc__ or ""
                    ok = ok or lines[i - 1].lstrip().startswith("#:") or name in doc
        assert ok, f"constant {name} is not documented where it is defined"


def test_version_comes_from_the_package_metadata():
    """``__version__`` is defined once, in pyproject.toml."""
    from importlib.metadata import version

    assert a.__version__ == version("adhesive_shell")


#: The submodules reached as ``adhesive_shell.<name>`` (the second tier).
SUBMODULES = ("optim", "energy", "mesh", "solve", "observables", "sweep", "transition",
              "paper", "fitting", "implicit", "stability", "arclength", "neb", "compress",
              "progress", "checks", "precondition", "geometry", "selfcontact", "archive",
              "exporting", "measurement", "parallel", "batching", "memory", "cache")


def _submodule_public():
    import importlib

    out = []
    for module in SUBMODULES:
        mod = importlib.import_module(f"adhesive_shell.{module}")
        out += [(module, name, getattr(mod, name, None)) for name in mod.__all__]
    return out


SUB_PUBLIC = _submodule_public()


@pytest.mark.parametrize("module, name, obj", SUB_PUBLIC,
                         ids=[f"{m}.{n}" for m, n, _ in SUB_PUBLIC])
def test_submodule_names_exist_and_are_documented(module, name, obj):
    assert obj is not None, f"adhesive_shell.{module}.__all__ names {name}, which it lacks"
    if inspect.isfunction(obj) or inspect.isclass(obj):
        doc = _own_doc(obj)
        assert doc and len(doc) > 40, f"adhesive_shell.{module}.{name} has no docstring of its own"


OPTIM = [(n, o) for m, n, o in SUB_PUBLIC if m == "optim" and (inspect.isfunction(o)
                                                                or inspect.isclass(o))]


@pytest.mark.parametrize("name, obj", OPTIM, ids=[n for n, _ in OPTIM])
def test_optim_callable_is_documented(name, obj):
    test_public_callable_is_documented(name, obj)
