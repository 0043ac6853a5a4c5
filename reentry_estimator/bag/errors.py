"""The errors of bag/, and the escaping that keeps a name read from a file fit to print in one.

``BagError`` is what a caller is told: a bag (or a message in it) that cannot be read as asked is
bad input, so it is a ``ValueError`` and falls in every tool's one failure set. ``Fault`` never
leaves bag/: the framing raises it where it finds damage, and the reader turns it into a BagError
naming the file, or, salvaging, into a report.
"""

from __future__ import annotations


class BagError(ValueError):
    """A bag that cannot be read as asked; the message names the file and what was wrong."""


class Fault(Exception):
    """Damage found inside a file; the reader turns it into a BagError, or a salvage report."""


class UnknownTypeError(LookupError):
    """The type (or one it contains) has no installed interface files here."""


def printable(text: object) -> str:
    """``text`` with its control characters escaped: a name from a file must not garble a terminal."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))
