"""The benchmark scripts' own logic (their measurements live in benchmarks/*.md)."""

from __future__ import annotations

import importlib.util

from tests.conftest import REPO


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, REPO / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_bench_metrics_keeps_the_hand_written_sections_of_its_table(tmp_path):
    bench = _script("bench_metrics")
    path = tmp_path / "METRICS.md"
    assert bench._later_sections(path) == ""  # no file yet
    path.write_text("# Reconstruction metrics\n\nold table\n")
    assert bench._later_sections(path) == ""  # nothing but its own table
    hand = "## By hand\n\nmeasured with `groomfit eval recon`\n"
    path.write_text("# Reconstruction metrics\n\nold table\n\n" + hand)
    assert bench._later_sections(path) == "\n" + hand
