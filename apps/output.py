"""What every command prints: the helpers the ``cmd_*`` modules share.

Imports no command, so a command can import it without pulling in
:mod:`apps.cli` (which imports every command).
"""

from __future__ import annotations

import contextlib
import json
import os
import sys


def print_json(payload: dict) -> None:
    """Print a command's numbers as one JSON object (snake_case keys, units in names)."""
    print(json.dumps(payload, indent=2, sort_keys=True))


@contextlib.contextmanager
def native_output_to_stderr():
    """Send what native libraries write to the process's stdout (file
    descriptor 1) to stderr while the block runs, so that ``--json`` stays one
    parseable object: OpenBLAS inside pycolmap prints race warnings such as
    ``BLAS : Bad memory unallocation!`` to stdout now and then."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no file descriptor 1 (an embedded interpreter)
        yield
        return
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
