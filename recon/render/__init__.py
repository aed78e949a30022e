"""Synthetic captures: render a groom on a head into a folder of photos.

The output is what a capture team would hand groomfit, plus the truth:

```
CAPTURE/
  images/view_000.png ...     RGB renders (8-bit sRGB)
  masks/view_000.png ...      hair masks (255 = hair)
  sparse/0/                   COLMAP model (pycolmap): cameras, images, sparse points
  gt/groom.<ext>              the ground-truth groom, in the capture frame
  gt/orient/<stem>_orient.npy ground-truth 2D orientation (float32 H x W, radians in
                              [0, pi), NaN where no hair is visible)
  gt/orient/<stem>_conf.npy   coverage x coherence of the visible hair, in [0, 1]
  gt/head_transform.json      template-head -> capture similarity ({"matrix": 4x4})
  gt/render.json              the render settings
```

How a view is made (everything on the CPU in torch, no GL):

- the head mesh is rasterised into a depth buffer
  (:func:`recon.raster.rasterize_triangles`);
- strands are cut into sub-pixel samples along their projected polylines and
  z-buffered against each other and the head
  (:func:`recon.raster.splat_polylines`); the
  nearest sample per pixel wins, so hair and head occlude properly;
- the winning samples are shaded: per-strand albedo jitter, a Kajiya-Kay
  diffuse + two specular lobes along the strand tangent, and light
  transmittance through the hair from deep shadow maps (a key-light map for
  self-shadowing, a few sky directions for ambient occlusion);
- the head is Lambert-shaded skin that receives the hair's shadow;
- everything is rendered at ``supersample`` times the size and averaged down,
  then a little sensor noise is added.

Ground-truth orientation is the projected tangent of the visible samples,
averaged in doubled-angle space over the supersamples.

Modules: :mod:`recon.render.scene` (settings, view-independent shading terms),
:mod:`recon.render.view` (one view), :mod:`recon.render.capture` (the folder).
The reconstruction never imports this package: it shares only the projection
(:mod:`recon.distortion`) and the rasteriser (:mod:`recon.raster`).
"""

from recon.render.capture import random_similarity, render_capture
from recon.render.scene import RenderConfig, Scene, make_scene
from recon.render.view import RenderedView, render_view

__all__ = [
    "RenderConfig",
    "RenderedView",
    "Scene",
    "make_scene",
    "render_view",
    "render_capture",
    "random_similarity",
]
