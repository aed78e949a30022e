"""The reconstruction benchmark: scenes, methods, and the scoring loop.

Scenes are synthetic captures rendered with :mod:`recon.render` at 16 views of
512² by default: held-out procedural grooms of distinct categories (seeds from
the ``bench`` split, never trained on) and the real grooms of
``../shared/data/real-dev`` registered onto the template head (rendered on
it, or on their own head meshes: ``*_own_head``). Rendered
scenes are cached (keyed by their settings) so reruns only pay for the
methods.

A method turns a capture folder into a groom in the capture's frame. Every
method reads the capture through :func:`recon.capture.load_capture`, like a
user's; none sees ``gt/``. Each (scene, method) runs in a fresh process so
``seconds`` and ``peak_rss_mb`` are its own; scoring (:func:`recon.metrics.scores`)
happens afterwards, against ``gt/groom.*``.

Methods are registered in :data:`METHODS`; the reconstruction adds its stages
there under their own names and the full pipeline as ``full``. Every prior of
:mod:`prior.registry` is also a method, ``prior:NAME`` (the full pipeline with
that prior; :func:`prior_method` maps ``groomgen`` to ``full`` and ``none`` to
``points``, which are the same runs), so ``groomfit bench --priors all``
compares priors on the same scenes (:func:`priors_markdown`, :func:`prior_figure`).

One module per part:

* :mod:`recon.bench.scenes` -- :class:`BenchScene`, :data:`SCENES`, the real
  grooms' registration and the cached render (:func:`build_scene`);
* :mod:`recon.bench.methods` -- the methods, :data:`METHODS`,
  :func:`method_names`, :func:`prior_method`;
* :mod:`recon.bench.run` -- each run in its own process (:func:`run_method`)
  and the scoring loop (:func:`run_bench`);
* :mod:`recon.bench.tables` -- the Markdown tables;
* :mod:`recon.bench.figures` -- the prior comparison's figure.
"""

from __future__ import annotations

from recon.bench.figures import prior_figure, prior_predictions
from recon.bench.methods import (
    DEFAULT_METHODS,
    METHODS,
    capture_alignment,
    method_names,
    place_in_capture,
    prior_method,
    resolve_method,
)
from recon.bench.run import messiness_mm, peak_rss_mb, run_bench, run_dir, run_method
from recon.bench.scenes import (
    RENDER_VERSION,
    SCENES,
    BenchScene,
    build_scene,
    mesh_scale,
    real_dev_dir,
    register_real_groom,
    scene_groom,
    scene_key,
)
from recon.bench.tables import priors_markdown, results_markdown

__all__ = [
    "BenchScene",
    "SCENES",
    "RENDER_VERSION",
    "METHODS",
    "DEFAULT_METHODS",
    "build_scene",
    "capture_alignment",
    "mesh_scale",
    "messiness_mm",
    "method_names",
    "peak_rss_mb",
    "place_in_capture",
    "prior_figure",
    "prior_method",
    "prior_predictions",
    "priors_markdown",
    "real_dev_dir",
    "register_real_groom",
    "resolve_method",
    "results_markdown",
    "run_bench",
    "run_dir",
    "run_method",
    "scene_groom",
    "scene_key",
]
