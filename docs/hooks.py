"""MkDocs hook: generated reference text (forcectl.cli.docgen) in place of ``<!-- forcectl:NAME ARG -->`` markers.

An unknown marker raises, so the build fails instead of publishing a page with a hole in it.
"""
from __future__ import annotations

import re

from forcectl.cli import docgen

_MARK = re.compile(r"<!--\s*forcectl:([a-z-]+)(?:\s+([^>]*?))?\s*-->")


def on_page_markdown(markdown, page, config, files):  # noqa: ARG001 - MkDocs' hook signature
    return _MARK.sub(lambda m: docgen.render(m.group(1), m.group(2)), markdown)
