"""Shared by the command tests: the flags that make a reconstruction of the
tiny rendered capture (the ``capture`` fixture of tests/conftest.py) take
seconds, and the CLI in this process."""

from __future__ import annotations

FAST = ["--hairstyle-steps", 2, "--strand-steps", 2, "--candidates", 2, "--no-bank",
        "--duplicates", 1, "--wisps", 0, "--max-image-size", 96, "--no-report", "--no-grow",
        "--dense-steps", 0]  # fmt: skip
"""``groomfit reconstruct`` flags for a seconds-long fit of :func:`capture`. Without
the procedural bank: scoring its 56 candidates was half of each fit (its wiring is
tests/recon/test_hairstyle_bank.py's), without stage 5b (its geometry stage
is most of a tiny fit; tests/recon/test_fit.py runs it) and without stage 5
(tests/recon/test_dense_fit.py runs it; test_cmd_reconstruct.py's DENSE turns it on)."""


def cli(*argv) -> int:
    """``groomfit ARGV...`` in this process; the exit code."""
    from apps.cli import main

    return main([str(a) for a in argv])
