"""groomfit's generative hair model and everything it needs.

Conventions (written once, here; every module follows them)
-----------------------------------------------------------
Units
    Metres everywhere in memory and, by default, in files. Metrics are reported
    in millimetres and degrees. Exporters take ``units="cm"`` for Unreal/Blender.

Head frame
    Right-handed, +y up (gravity is -y), +z out of the face, +x the subject's
    left. The template head's origin is the midpoint between the ear canals.

Strands
    A strand is a polyline of L = 100 points resampled uniformly by arc length;
    point 0 is the root on the scalp. Shapes: strands ``(N, 100, 3)``, batched
    ``(B, N, 100, 3)``, latent-map ``(B, 64, 24, 32)`` (channels first),
    baldness ``(B, 1, 24, 32)``. Shapes are checked on entry.

Frequency code
    459 values per strand (paper Sec. 3.1); the memory layout is documented
    once, in :mod:`prior.freq_code`.

Scalp UV
    A regular grid of ``(rows, cols)`` = 24 x 32 (guides) or 216 x 288 (dense).
    Row index grows from the forehead towards the nape, column index from the
    subject's right (-x) to the left (+x); mirroring the head left/right is a
    column flip. See :mod:`prior.head`.

Cameras
    OpenCV convention: world-to-camera ``R (3, 3)``, ``t (3,)``, intrinsics
    ``K (3, 3)``, pixel centres at integer coordinates. A 2D orientation
    theta in [0, pi) is the undirected angle from the image +x axis towards +y
    (down).

Device and determinism
    The device comes from the inputs; every path runs on the CPU. Every random
    step takes a seed or a ``torch.Generator``.
"""

__all__ = ["GroomfitError"]


class GroomfitError(Exception):
    """An error caused by the user's input (bad file, bad argument).

    The CLI prints its message as one line and exits with code 2; anything
    else that escapes is a bug.
    """
