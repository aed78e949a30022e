"""Shared by the command tests: a tiny rendered capture and the flags that
make a reconstruction of it take seconds."""

from __future__ import annotations

import pytest

from tests.conftest import tiny_capture

FAST = ["--hairstyle-steps", 2, "--strand-steps", 2, "--candidates", 2, "--duplicates", 1,
        "--wisps", 0, "--max-image-size", 96, "--no-report"]  # fmt: skip
"""``groomfit reconstruct`` flags for a seconds-long fit of :func:`capture`."""


def cli(*argv) -> int:
    """``groomfit ARGV...`` in this process; the exit code."""
    from apps.cli import main

    return main([str(a) for a in argv])


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """A 6-view 96² capture of a bob, in a random similarity frame."""
    from recon.render import random_similarity

    return tiny_capture(tmp_path_factory.mktemp("capture"), "bob", 3, 1500, views=6,
                        frame=random_similarity(2))  # fmt: skip
