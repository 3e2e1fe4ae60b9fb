"""The command line: the only package that parses arguments or prints for the user.

``forcectl`` (:func:`main`) builds one :mod:`argparse` parser from the command modules of this
package; each command module turns options into a call of the library and its result into text.
"""
from __future__ import annotations

from forcectl.cli.main import build_parser, main

__all__ = ["main", "build_parser"]
