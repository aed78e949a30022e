"""2D hair orientation and confidence maps from a bank of Gabor filters.

The method of Paris et al. 2004 / Chai et al. 2012: filter the grayscale image
with ``n_orient`` oriented Gabor kernels, take the orientation of the strongest
response per pixel (refined between bins), and measure how peaked the response
is over the bank. By default the result is then smoothed over ~2 px in
doubled-angle space and the confidence multiplied by the local coherence
(``OrientationConfig.smoothing``; 0 gives the plain per-pixel argmax).

* :func:`gabor_bank` -- the ``(n_orient, 1, k, k)`` even and odd kernels.
* :func:`filter_responses` -- batched torch responses ``(B, n_orient, H, W)``
  (``conv2d``; CPU or CUDA, the device of the input).
* :func:`orientation_from_responses` -- argmax, sub-bin refinement, confidence.
* :func:`orientation_maps` -- the whole path for a batch of views, masked,
  a few views at a time.
* :func:`reference_responses` / :func:`reference_orientation` -- the OpenCV
  reference (``cv2.getGaborKernel`` + ``cv2.filter2D``, numpy post-processing)
  the torch path is tested against.
* :func:`orientation_preview`, :func:`save_orientation`,
  :func:`load_orientation`, :func:`angular_error_deg`.

Convention (SPEC §2): theta in [0, pi) is the undirected angle of the *strand*
from image +x towards +y (down, the row index): a horizontal strand is 0, a
vertical one pi/2, one running from pixel (x, y) = (0, 0) to (10, 10) is pi/4.
OpenCV's ``getGaborKernel`` ``theta`` is the direction of the stripe *normal*,
so bank entry ``i`` (strand angle ``i * pi / n``) is OpenCV's
``theta = i * pi / n + pi / 2``.

Kernel (pixel offsets ``(x, y)`` from the kernel centre, x right, y down)::

    u = x cos(a) + y sin(a)        # across the strand, a = strand angle + pi/2
    v = -x sin(a) + y cos(a)       # along the strand
    envelope = exp(-(u^2 + gamma^2 v^2) / (2 sigma^2))
    even = envelope * cos(2 pi u / lambda) - mean       # zero DC
    odd  = envelope * sin(2 pi u / lambda)              # == OpenCV psi = pi/2

Each kernel is divided by its gain to a matched unit-amplitude sinusoid, so a
response of 1 means "stripes of contrast amplitude 1" (images are in [0, 1]).
``even`` equals OpenCV's ``psi = 0`` kernel minus its mean, ``odd`` equals
OpenCV's ``psi = pi/2`` kernel exactly (OpenCV stores kernels point-mirrored,
which leaves ``even`` unchanged and, with the sin/cos phase shift, makes
``odd`` come out as written).

Response (``OrientationConfig.response``):

* ``"energy"`` (default): ``sqrt(even^2 + odd^2)``, the local energy of the
  quadrature pair. It does not depend on where in a strand's cross-section
  the pixel lies (crest, flank, gap), so the orientation is as good between
  strands as on them; measured on synthetic hair (benchmarks/ORIENTATION.md)
  it is the more accurate choice.
* ``"even"``: ``|even|`` as in Chai et al. 2012; half the convolutions, but
  the response nearly vanishes on a strand's flanks and the orientation there
  is noisier.

Confidence (normalised Paris et al. 2004): with ``F_i`` the responses,
``k`` the argmax and ``d_i`` the undirected angle between bin ``i`` and bin
``k`` (radians)::

    conf = sqrt(sum_i d_i^2 (F_k - F_i)^2 / sum_i d_i^2) / (F_k + eps)

It lies in [0, 1): 0 for a flat response (no preferred orientation) and near
1 only if every other orientation responds with nothing. Dividing by ``F_k``
makes it independent of contrast, and ``eps`` (response units, i.e. contrast
amplitude) makes it fall to 0 where there is no texture at all. Clean stripes
or strands score 0.8-0.97; white noise (no structure, but oriented at the
filter's scale by chance) has a median of 0.35-0.5 before smoothing, and the
smoothing's coherence factor lowers it further, since noise orientations are
incoherent. Pixels with ``conf >= CONFIDENT`` (0.5) are "confident"; the
benchmark (benchmarks/ORIENTATION.md) sweeps the threshold on synthetic hair
and on rendered captures: error falls and coverage shrinks as it rises, with
no sharp knee, so 0.5 is a middle choice (0.3-0.4 for more coverage, 0.6-0.7
for fewer, cleaner pixels).

Iterative refinement (Chai et al. 2012): each of ``iterations`` extra passes
filters the previous pass's unnormalised confidence (the numerator above,
scaled to a 99th percentile of 1 per view) with the same bank; each pixel keeps
the estimate of the pass in which it was most confident (plain replacement,
as in the paper, was worse in every measured case). With the energy response
one pass lowers the mean error by ~25 % (it fixes gross errors) but not the
median, at twice the time (benchmarks/ORIENTATION.md), so the default is 0.

Image borders are reflected (``BORDER_REFLECT_101``): within ``ksize // 2``
pixels of the image edge the filters see a mirrored image, and on the edge row
itself theta and pi - theta respond identically.

Threads: on a shared CPU, torch's OpenMP threads spin while they wait for each
other; set ``OMP_WAIT_POLICY=PASSIVE`` before importing torch (or use one
thread), see the benchmark.
"""

from __future__ import annotations

from recon.orientation.config import CONFIDENT, OrientationConfig, angular_error_deg, bank_angles
from recon.orientation.files import load_orientation, orientation_preview, save_orientation
from recon.orientation.gabor import filter_responses, gabor_bank, orientation_from_responses
from recon.orientation.maps import orientation_maps, to_gray
from recon.orientation.reference import reference_orientation, reference_responses

__all__ = [
    "CONFIDENT",
    "OrientationConfig",
    "angular_error_deg",
    "bank_angles",
    "filter_responses",
    "gabor_bank",
    "load_orientation",
    "orientation_from_responses",
    "orientation_maps",
    "orientation_preview",
    "reference_orientation",
    "reference_responses",
    "save_orientation",
    "to_gray",
]
