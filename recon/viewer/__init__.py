"""An interactive 3D viewer of runs, captures and groom files (``groomfit view``).

:mod:`recon.viewer.scene` reads a path into a :class:`ViewScene` (one frame,
the capture's); :mod:`recon.viewer.display` turns strands into what a browser
can draw (subset, colours, segments); :mod:`recon.viewer.server` shows it with
viser, live (:func:`serve`) or as one offline HTML page (:func:`scene_html`).
"""

from recon.viewer.scene import CameraView, ViewScene, load_view_scene
from recon.viewer.server import DEFAULT_MAX_STRANDS, Viewer, scene_html, serve

__all__ = ["DEFAULT_MAX_STRANDS", "CameraView", "ViewScene", "Viewer", "load_view_scene",
           "scene_html", "serve"]  # fmt: skip
