"""mkdocs hooks (mkdocs.yml ``hooks:``): the docstrings' reStructuredText cross-reference
roles, rendered by mkdocstrings as plain text, read as code on the API pages.

``:class:`PlannerSpec``` becomes ``PlannerSpec`` in code type, and a paragraph that
ends with ``::`` before a literal block ends with one colon, as it reads in the source.
"""

from __future__ import annotations

import re
from typing import Any

_ROLE = re.compile(r":(?:py:)?(?:class|mod|func|meth|attr|data|exc|obj|const):(?=<code>)")
_LITERAL_INTRO = re.compile(r"::</p>")


def on_page_content(html: str, **kwargs: Any) -> str:
    return _LITERAL_INTRO.sub(":</p>", _ROLE.sub("", html))
