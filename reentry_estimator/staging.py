"""Outputs written whole or not at all: under a temporary name beside them, renamed into place at
the end. Here, not in cli.py, because batch's workers write estimates bags too and must not import
the command (it takes the signals over when run as one)."""

import os
import secrets
from contextlib import contextmanager
from pathlib import Path


def _partial(path):
    """A fresh name beside ``path`` (hidden, same suffix) to write it under until it is whole."""
    return path.with_name(f".{path.name}.{secrets.token_hex(4)}.partial{path.suffix}")


@contextmanager
def staged(path):
    """A temporary path beside ``path`` to write it under (its folder made first); renamed onto
    ``path`` when the block ends, removed if it ends with an exception (Ctrl-C too): an output is
    replaced whole or not at all, and an earlier run's stays as it was until then."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _partial(path)
    try:
        yield tmp
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if tmp.exists():
        os.replace(tmp, path)
