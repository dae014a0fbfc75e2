"""Griffe extension for the docs build: Sphinx cross-reference roles in docstrings
(:class:`~adhesive_shell.solve.Relaxation`, :func:`relax`, :mod:`adhesive_shell.plot` ...)
become Markdown code spans (`Relaxation`, `relax`, `adhesive_shell.plot`), as a reader of
the source sees them, instead of the raw role text. Loaded by mkdocs.yml (mkdocstrings,
``extensions``); nothing in the package imports it."""

from __future__ import annotations

import re

import griffe

_ROLE = re.compile(r":(?:py:)?(?:class|func|mod|data|meth|attr|exc|obj):`(~?)([^`]+)`")


def _code(match: re.Match) -> str:
    short, target = match.group(1), match.group(2).strip()
    return f"`{target.rsplit('.', 1)[-1] if short else target}`"


class SphinxRoles(griffe.Extension):
    """Rewrite every docstring's Sphinx roles as code spans, once per object."""

    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is not None and ":`" in obj.docstring.value:
            obj.docstring.value = _ROLE.sub(_code, obj.docstring.value)
