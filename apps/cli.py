"""``groomfit`` entry point: builds the parser from the command modules and
turns user errors into one line on stderr and exit code 2."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import warnings
from importlib.metadata import PackageNotFoundError, version

# OpenMP threads that spin while they wait make torch ~10x slower when other
# processes share the cores (a busy laptop, parallel batch runs); waiting
# passively costs next to nothing on an idle machine. Read once, when torch
# loads, so it must be set before any command imports it.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from apps import (
    cmd_batch,
    cmd_bench,
    cmd_calibrate,
    cmd_convert,
    cmd_dataset,
    cmd_demo,
    cmd_densify,
    cmd_eval,
    cmd_geometry,
    cmd_head,
    cmd_orient,
    cmd_priors,
    cmd_reconstruct,
    cmd_render,
    cmd_sample,
    cmd_synth,
    cmd_train,
    cmd_view,
)
from prior import GroomfitError

COMMANDS = (
    cmd_demo,
    cmd_reconstruct,
    cmd_batch,
    cmd_view,
    cmd_priors,
    cmd_head,
    cmd_convert,
    cmd_synth,
    cmd_dataset,
    cmd_train,
    cmd_sample,
    cmd_densify,
    cmd_eval,
    cmd_geometry,
    cmd_orient,
    cmd_render,
    cmd_calibrate,
    cmd_bench,
)


def _version() -> str:
    try:
        return version("groomfit")
    except PackageNotFoundError:  # running from a checkout without install
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="groomfit",
        description="Strand-level 3D hair capture from calibrated multi-view photos.",
    )
    parser.add_argument("--version", action="version", version=f"groomfit {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in COMMANDS:
        module.add_parser(sub)
    return parser


class Terminated(Exception):
    """SIGTERM, raised where the command is, so that its writes clean up."""


def _terminate(signum, frame) -> None:
    raise Terminated


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    previous, show = None, warnings.showwarning

    def one_line(message, category, filename, lineno, file=None, line=None) -> None:
        print(f"groomfit {args.command}: warning: {message}", file=sys.stderr)

    warnings.showwarning = one_line  # as the errors: no source file and line
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return int(args.run(args) or 0)
    except GroomfitError as e:
        print(f"groomfit {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"groomfit {args.command}: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print(f"groomfit {args.command}: terminated", file=sys.stderr)
        return 143
    finally:
        warnings.showwarning = show
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
