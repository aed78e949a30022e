"""What every command prints: the helpers the ``cmd_*`` modules share.

Imports no command, so a command can import it without pulling in
:mod:`apps.cli` (which imports every command).
"""

from __future__ import annotations

import json


def print_json(payload: dict) -> None:
    """Print a command's numbers as one JSON object (snake_case keys, units in names)."""
    print(json.dumps(payload, indent=2, sort_keys=True))
