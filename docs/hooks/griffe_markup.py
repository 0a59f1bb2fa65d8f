"""A griffe extension for the API reference: the package's docstrings, read as Markdown.

The docstrings are Google style with a few habits from Sphinx that griffe's Markdown does not
share, so this rewrites them for the docs (the sources stay as they are):

* ``Example:`` sections become ``Examples:``. griffe reads only the plural as an examples
  section (code, highlighted as a Python session); any other heading is an admonition of plain
  Markdown, where a doctest's ``>>>`` lines would run together into one paragraph.
* Sphinx roles such as ``:class:`~terl_wrappers.TrajectoryEntropyModel``` become inline code
  (``TrajectoryEntropyModel``; a leading ``~`` keeps only the last part of the name), instead of
  showing the role's markup.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

SINGULAR_EXAMPLE_HEADING = re.compile(r"^(\s*)Example:\s*$", re.MULTILINE)
SPHINX_ROLE = re.compile(r":(?:class|func|meth|attr|data|mod|exc|obj):`(~?)([^`]+)`")


def _role_as_code(match: re.Match[str]) -> str:
    name = match.group(2)
    if match.group(1):
        name = name.rsplit(".", 1)[-1]
    return f"`{name}`"


class DocstringMarkup(griffe.Extension):
    """Rewrites ``Example:`` headings and Sphinx roles in every docstring."""

    def on_object(self, *, obj: griffe.Object, **kwargs: Any) -> None:
        """Rewrite ``obj``'s docstring, if it has one."""
        if obj.docstring is not None:
            text = SINGULAR_EXAMPLE_HEADING.sub(r"\1Examples:", obj.docstring.value)
            obj.docstring.value = SPHINX_ROLE.sub(_role_as_code, text)
