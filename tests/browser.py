"""Headless Chromium for the browser tests, and the README's viewer screenshot.

The tests drive Debian's ``chromium`` (``apt-get install chromium``) through
playwright (a dev dependency; it downloads no browser of its own here) with
software WebGL. Without either, :func:`browser` skips with a message that
says what to install.

The README's picture is made by the same code the tests check::

    groomfit demo                       # writes demo-out/
    python -m tests.browser demo-out docs/viewer.png
"""

from __future__ import annotations

import argparse
import contextlib
import shutil
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--ignore-gpu-blocklist"]  # fmt: skip
VIEWPORT = {"width": 800, "height": 600}


def chromium_path() -> str | None:
    """The Chromium executable, or None."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if path := shutil.which(name):
            return path
    return None


def why_not() -> str | None:
    """Why the browser tests cannot run here, or None when they can."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install -e '.[dev]')"
    if chromium_path() is None:
        return "headless Chromium not found (Debian: apt-get install chromium)"
    return None


@dataclass
class Page:
    """What a page did: its screenshot ``(H, W, 3)`` uint8 RGB, the console
    errors and uncaught exceptions, and how long it took to draw (s)."""

    image: np.ndarray
    errors: list[str] = field(default_factory=list)
    seconds: float = 0.0


def _drawn(page, selector: str, timeout_s: float) -> None:
    """Wait until ``selector``'s canvas exists and two animation frames have
    passed (each at most ``timeout_s``: a hidden page gets no frames)."""
    page.wait_for_selector(selector, timeout=timeout_s * 1000)
    wait = "(ms) => new Promise(r => { requestAnimationFrame(() => r()); setTimeout(r, ms); })"
    for _ in range(2):
        page.evaluate(wait, timeout_s * 1000)


def open_page(url: str, *, canvas: str = "canvas", frame: str | None = None,
              timeout_s: float = 60.0, until=None, then=None) -> Page:  # fmt: skip
    """Load ``url`` in headless Chromium, wait for the 3D canvas (inside the
    iframe ``frame`` when given) to draw, and take a screenshot.

    Args:
        until: ``until(image) -> bool``: screenshot again until it holds (the
            scene arrives after the canvas; e.g. ``hair_pixels(im) > 0.02``)
            or ``timeout_s`` has passed; :attr:`Page.seconds` is when it held.
        then: ``then(page)`` (a playwright page or frame: click, wait) called
            after that; the returned screenshot is taken after it.
    """
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium_path(), args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport=VIEWPORT)
            errors: list[str] = []
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            t0 = time.perf_counter()
            page.goto(url)
            target = page
            if frame is not None:  # on screen: an iframe below the fold gets no frames
                element = page.wait_for_selector(frame, timeout=timeout_s * 1000)
                element.scroll_into_view_if_needed()
                target = element.content_frame()
            shown = page.locator(frame) if frame is not None else page

            def shot() -> np.ndarray:
                _drawn(target, canvas, timeout_s)
                return _decode(shown.screenshot(timeout=timeout_s * 1000))

            image = shot()
            while until is not None and not until(image) and time.perf_counter() - t0 < timeout_s:
                image = shot()
            seconds = time.perf_counter() - t0
            if then is not None:
                then(target)
                image = shot()
        finally:
            browser.close()
    return Page(image, errors, seconds)


def _decode(png: bytes) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB of a PNG."""
    import cv2

    rgb = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
    return np.ascontiguousarray(rgb)


def hair_pixels(image: np.ndarray) -> float:
    """Fraction of the middle third of ``image`` in saturated colours: the
    strands' (direction colours), not the grey head or the white page."""
    h, w = image.shape[:2]
    mid = image[h // 3 : 2 * h // 3, w // 3 : 2 * w // 3].astype(np.int32)
    saturation = mid.max(-1) - mid.min(-1)
    return float((saturation > 80).mean())


def strands_drawn(image: np.ndarray) -> bool:
    """Whether a screenshot shows strands where the head is (``open_page``'s ``until``)."""
    return hair_pixels(image) > 0.02


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def viewing(path, **serve_args):
    """``groomfit view PATH`` in this process on a free port; yields its URL."""
    from recon.viewer import load_view_scene, serve
    from recon.viewer.server import stop

    port = free_port()
    viewer = serve(load_view_scene(path), port=port, **serve_args)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        stop(viewer.server)


def main(argv: list[str] | None = None) -> int:
    """Screenshot ``groomfit view RUN`` into a PNG (the README's picture)."""
    import cv2

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path, help="a run folder (e.g. demo-out)")
    parser.add_argument("png", type=Path, help="the screenshot to write")
    args = parser.parse_args(argv)
    if reason := why_not():
        raise SystemExit(f"cannot take the screenshot: {reason}")
    with viewing(args.run) as url:
        page = open_page(url, until=strands_drawn)
    args.png.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.png), page.image[..., ::-1])
    print(f"wrote {args.png} ({page.seconds:.1f} s to draw, {len(page.errors)} console errors)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
