"""A griffe extension for the API reference: show the docstrings' Sphinx roles as code.

The docstrings write cross-references as Sphinx does (:class:`Result`, :func:`run_ensemble`);
Markdown has no such roles, so they would render as ":class:" before the name. This drops the
role and keeps the name as inline code. It edits the text griffe reads, not the source.
"""

from __future__ import annotations

import re

import griffe

_ROLE = re.compile(r":(?:py:)?(?:class|func|data|meth|attr|mod|exc|obj):`~?([^`]+)`")


class SphinxRoles(griffe.Extension):
    def on_instance(self, *, obj, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = _ROLE.sub(r"`\1`", obj.docstring.value)
