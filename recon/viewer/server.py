"""The 3D viewer on viser: a :class:`recon.viewer.scene.ViewScene` in the browser.

:func:`serve` starts a viser server (nothing to install in the browser, no
GPU on the server) with the scene and its controls; :func:`scene_html` makes
the same 3D scene as one self-contained HTML page (no server, opens offline:
the report's ``report/scene.html``).

Layers, each a toggle: the groom (line segments, coloured by
:mod:`recon.viewer.display`'s modes), the guides, the ground truth, the head,
the cameras (frustums with their photos), the geometry stage's line field
(points coloured by tangent) and hair volume (its surface voxels). A click on
a camera moves the view to that camera and shows its photo with the mask's
outline and the projected strands in the side panel. For a run, the Refine
panel densifies the fitted guides again with other wisps, stickiness and
noise (:mod:`recon.viewer.redensify`) and exports the groom shown.
"""

from __future__ import annotations

import contextlib
import io
import socket
import threading
import time
from pathlib import Path

import numpy as np

from prior import GroomfitError
from recon.viewer.display import COLOR_MODES, display_strands, point_colors, to_segments
from recon.viewer.scene import ViewScene

__all__ = [
    "DEFAULT_MAX_STRANDS",
    "DRAW_MODES",
    "Viewer",
    "check_port",
    "scene_html",
    "serve",
    "stop",
]

DEFAULT_MAX_STRANDS = 5000
"""Strands drawn by default: 5K strands of 48 points, drawn as points, load in
seconds even in a browser without a GPU (software WebGL: headless Chromium on
2 cores draws 240K points in about a second, where line segments of the same
strands take tens of seconds; ``--draw lines`` or the GUI switches)."""
DRAW_MODES = ("points", "lines")
POINTS_PER_STRAND = 48

GROOM_COLOR = (205, 150, 60)  # the hair colour the browser tests look for
GUIDE_COLOR = (40, 120, 230)
TRUTH_COLOR = (60, 190, 90)
HEAD_COLOR = (200, 200, 205)
STAGE_COLORS = ((150, 90, 200), (230, 120, 40))


def check_port(host: str, port: int) -> None:
    """Raise :class:`GroomfitError` when ``host:port`` cannot be bound (viser
    would silently move to the next free port)."""
    if not 0 < port < 65536:
        raise GroomfitError(f"port must be in 1..65535, not {port}")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError as e:
            raise GroomfitError(
                f"port {port} on {host} is in use ({e.strerror}); pass --port"
            ) from None


def _extent(scene: ViewScene) -> tuple[np.ndarray, float]:
    """Centre ``(3,)`` and radius of what the scene shows (for frustum sizes)."""
    parts = [p.reshape(-1, 3) for p in (scene.groom, scene.guides, scene.truth) if p is not None]
    if scene.head is not None:
        parts.append(scene.head[0])
    if not parts and scene.views:
        parts = [np.stack([v.camera.center for v in scene.views])]
    pts = np.concatenate(parts) if parts else np.zeros((1, 3))
    lo, hi = pts.min(0), pts.max(0)
    return (lo + hi) / 2, max(float(np.linalg.norm(hi - lo)) / 2, 1e-3)


def _wxyz(rotation: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) of a ``(3, 3)`` rotation."""
    import viser.transforms as vtf

    return vtf.SO3.from_matrix(np.asarray(rotation, np.float64)).wxyz


def _fov(camera) -> float:
    """Vertical field of view (radians)."""
    return float(2 * np.arctan2(camera.height / 2, camera.K[1, 1]))


class Viewer:
    """The scene's nodes on a viser server (``server.scene``) and, for a live
    server, its GUI.

    Args:
        server: a ``viser.ViserServer``.
        scene: what to show.
        max_strands: groom strands drawn.
        color: the groom's colour mode (:data:`recon.viewer.display.COLOR_MODES`).
        gui: add the controls (a live server; not for :func:`scene_html`).
    """

    def __init__(self, server, scene: ViewScene, max_strands: int = DEFAULT_MAX_STRANDS,
                 color: str = "direction", gui: bool = True, draw: str = "points") -> None:  # fmt: skip
        if draw not in DRAW_MODES:
            raise GroomfitError(f"draw must be one of {', '.join(DRAW_MODES)}, not {draw!r}")
        if color not in COLOR_MODES:
            raise GroomfitError(f"colour must be one of {', '.join(COLOR_MODES)}, not {color!r}")
        if color == "error" and scene.truth is None:
            raise GroomfitError("colour by error needs a ground truth (the capture's gt/)")
        self.server, self.scene = server, scene
        self.max_strands, self.color, self.draw = int(max_strands), color, draw
        self.centre, self.radius = _extent(scene)
        self.nodes: dict[str, object] = {}
        self.strands_slider = None  # the GUI's Strands-shown slider
        self._lock = threading.Lock()
        server.scene.set_up_direction(tuple(float(x) for x in scene.up))
        # a hemisphere light instead of viser's image-based lighting: building the
        # environment map is most of a page's first frame in a software renderer
        # (the 150K-strand demo run drew in 8-11 s with it, 3-8 s without)
        server.scene.configure_environment_map(None)
        server.scene.add_light_hemisphere("/light", sky_color=(255, 255, 255),
                                          ground_color=(120, 120, 130), intensity=2.0)  # fmt: skip
        ic = server.initial_camera
        ic.look_at = tuple(self.centre)
        ic.position = tuple(self.centre + self._front())
        ic.up = tuple(float(x) for x in scene.up)
        self._static_layers()
        self.draw_groom()
        if gui:
            self._gui()

    def _front(self) -> np.ndarray:
        """Where to look from, relative to the centre: towards the first camera
        (in front of its frustum, so that its photo does not fill the view),
        else from the head's front."""
        far = 2.5 * self.radius
        if self.scene.views:
            d = self.scene.views[0].camera.center - self.centre
            dist = np.linalg.norm(d)
            return d / max(dist, 1e-12) * min(far, 0.8 * dist)
        f = np.array([0.0, 0.0, 1.0])
        if self.scene.alignment is not None:
            f = self.scene.alignment.rotation @ f
        return f / np.linalg.norm(f) * far

    # -------------------------------------------------------------- layers
    def draw_groom(self) -> None:
        """(Re)draw the groom with the current strand count and colour mode."""
        s = self.scene
        if s.groom is None:
            return
        with self._lock:
            strands, _ = display_strands(s.groom, self.max_strands, POINTS_PER_STRAND)
            colors = point_colors(strands, self.color, head_distance=s.head_distance,
                                  truth=s.truth)  # fmt: skip
            visible = getattr(self.nodes.get("groom"), "visible", True)
            self.server.scene.remove_by_name("/groom")
            self.nodes["groom"] = self._strand_node("groom", strands, colors, visible)

    def _strand_node(self, name: str, strands: np.ndarray, colors: np.ndarray, visible: bool):
        """Strands ``(N, L, 3)`` with point ``colors (N, L, 3)`` as one node, in the draw mode."""
        if self.draw == "points":  # 0.6 mm points in a head-sized scene (radius ~15 cm)
            return self.server.scene.add_point_cloud(
                f"/{name}", strands.reshape(-1, 3), colors.reshape(-1, 3),
                point_size=0.0006 * self.radius / 0.15, visible=visible)  # fmt: skip
        seg, col = to_segments(strands, colors)
        return self.server.scene.add_line_segments(f"/{name}", seg, col, thickness=1.5,
                                                   thickness_units="screen", visible=visible)  # fmt: skip

    def _plain_node(self, name: str, strands: np.ndarray, color, visible: bool, cap: int):
        """At most ``cap`` of ``strands (N, L, 3)`` in one ``color`` (guides, truth)."""
        sub, _ = display_strands(strands, cap, POINTS_PER_STRAND)
        return self._strand_node(name, sub, np.broadcast_to(np.array(color, np.uint8), sub.shape),
                                 visible)  # fmt: skip

    def _static_layers(self) -> None:
        s, sc = self.scene, self.server.scene
        if s.head is not None:
            # no shadows: a software renderer spends seconds per frame on them
            self.nodes["head"] = sc.add_mesh_simple("/head", s.head[0], s.head[1], color=HEAD_COLOR,
                                                    cast_shadow=False, receive_shadow=False)  # fmt: skip
        if s.guides is not None:
            self.nodes["guides"] = self._plain_node("guides", s.guides, GUIDE_COLOR,
                                                    s.groom is None, self.max_strands)  # fmt: skip
        for k, (name, guides) in enumerate(s.stages.items()):  # the fit's earlier stages
            hue = STAGE_COLORS[k % len(STAGE_COLORS)]
            self.nodes[name] = self._plain_node(name.replace(" ", "_"), guides, hue, False,
                                                self.max_strands)  # fmt: skip
        if s.truth is not None:
            self.nodes["truth"] = self._plain_node("truth", s.truth, TRUTH_COLOR,
                                                   s.groom is None, self.max_strands)  # fmt: skip
        if s.lines is not None:
            pts, tan = s.lines
            self.nodes["line field"] = sc.add_point_cloud(
                "/line_field", pts, (np.abs(tan) * 255).astype(np.uint8),
                point_size=0.6 * s.voxel, visible=False)  # fmt: skip
        if s.volume is not None:
            self.nodes["volume"] = sc.add_point_cloud(
                "/volume", s.volume, (150, 150, 170), point_size=0.8 * s.voxel, visible=False
            )
        self.frustums = []
        for i, v in enumerate(s.views):
            cam = v.camera
            frustum = sc.add_camera_frustum(
                f"/cameras/{i:03d}", fov=_fov(cam), aspect=cam.width / cam.height,
                scale=0.08 * self.radius, image=_thumbnail(v.image), wxyz=_wxyz(cam.R.T),
                position=cam.center, thickness=1.5, thickness_units="screen",
            )  # fmt: skip
            frustum.on_click(lambda event, i=i: self.show_view(i, event.client))
            self.frustums.append(frustum)

    # -------------------------------------------------------------- views
    def overlay(self, index: int) -> np.ndarray:
        """``(H, W, 3)`` uint8: view ``index``'s photo with its mask's outline
        and the drawn strands projected into it."""
        import cv2

        from recon.report import draw_strands
        from recon.strand_view import project_strands

        v = self.scene.views[index]
        img = v.image.copy()
        strands = self.scene.groom if self.scene.groom is not None else self.scene.truth
        if strands is not None:
            sub, _ = display_strands(strands, min(self.max_strands, 4000))
            mesh = None
            if self.scene.head is not None:
                import trimesh

                mesh = trimesh.Trimesh(*self.scene.head, process=False)
            img = draw_strands(img, project_strands(sub, v.camera, mesh), color=GROOM_COLOR)
        contours, _ = cv2.findContours(v.mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                       cv2.CHAIN_APPROX_SIMPLE)  # fmt: skip
        cv2.drawContours(img, contours, -1, (255, 255, 255), 1, cv2.LINE_AA)
        return img

    def show_view(self, index: int, client=None) -> None:
        """Snap ``client``'s camera (every client when None) to view ``index``
        and show its photo overlay in the panel."""
        cam = self.scene.views[index].camera
        forward = cam.R[2]
        depth = float(np.dot(self.centre - cam.center, forward))
        clients = [client] if client is not None else list(self.server.get_clients().values())
        for c in clients:
            with c.atomic():
                c.camera.wxyz = _wxyz(cam.R.T)
                c.camera.position = cam.center
                c.camera.fov = _fov(cam)
                c.camera.look_at = cam.center + max(depth, 1e-3) * forward
        if "photo" in self.nodes:
            self.nodes["photo"].image = self.overlay(index)
            self.nodes["photo_label"].content = f"**View {index + 1}**: {cam.name}"

    # -------------------------------------------------------------- GUI
    def _gui(self) -> None:
        gui, s = self.server.gui, self.scene
        gui.add_markdown(f"**groomfit** · {s.title}")
        if s.groom is not None:
            modes = [m for m in COLOR_MODES if m != "error" or s.truth is not None]
            color = gui.add_dropdown("Colour", modes, initial_value=self.color)
            draw = gui.add_dropdown("Draw as", DRAW_MODES, initial_value=self.draw)
            n = len(s.groom)
            count = gui.add_slider("Strands shown", min=1, max=max(n, 2), step=1,
                                   initial_value=min(self.max_strands, n))  # fmt: skip
            self.strands_slider = count  # a re-densified groom has another strand count

            @color.on_update
            def _(_event) -> None:
                self.color = color.value
                self.draw_groom()

            @count.on_update
            def _(_event) -> None:
                self.max_strands = int(count.value)
                self.draw_groom()

            @draw.on_update
            def _(_event) -> None:
                self.draw = draw.value
                self.draw_groom()

        with gui.add_folder("Layers"):
            for name in [n for n in self.nodes if n != "groom"] + ["groom"] * (s.groom is not None):
                box = gui.add_checkbox(name, initial_value=bool(self.nodes[name].visible))
                box.on_update(lambda _e, name=name, box=box: setattr(self.nodes[name], "visible",
                                                                     box.value))  # fmt: skip
            if self.frustums:
                cams = gui.add_checkbox("cameras", initial_value=True)

                @cams.on_update
                def _(_event) -> None:
                    for f in self.frustums:
                        f.visible = cams.value

        if s.refine is not None and s.groom is not None:
            self._refine_gui()

        if s.views:
            with gui.add_folder("Views"):
                self.nodes["photo_label"] = gui.add_markdown("Click a camera to look through it.")
                self.nodes["photo"] = gui.add_image(_thumbnail(s.views[0].image), label="photo")
                pick = gui.add_slider("View", min=1, max=len(s.views), step=1, initial_value=1)
                pick.on_update(lambda _e: self.show_view(int(pick.value) - 1))

    # -------------------------------------------------------------- refine
    def redensify(self, settings, progress=None) -> int:
        """Replace the groom by the run's guides densified with ``settings``
        (:class:`recon.viewer.redensify.RefineSettings`) and redraw it; returns
        its strand count. The run's files are not changed."""
        strands = self.scene.refine(settings, progress=progress)
        self.scene.groom = strands
        if self.strands_slider is not None:
            self.strands_slider.max = max(len(strands), 2)
        self.draw_groom()
        return len(strands)

    def export(self, path) -> Path:
        """Write the groom shown, every strand, to ``path`` (relative: in the
        run folder) in the run's export frame."""
        return self.scene.refine.export(self.scene.groom, path)

    def _refine_gui(self) -> None:
        from recon.viewer.redensify import NOTE, RefineSettings

        gui, start = self.server.gui, self.scene.refine.settings
        with gui.add_folder("Refine"):
            gui.add_markdown(NOTE)
            wisps = gui.add_slider("Wisps", min=0, max=max(1000, start.wisps), step=10,
                                   initial_value=start.wisps)  # fmt: skip
            stick = gui.add_slider("Stickiness", min=0.0, max=max(1.0, start.stickiness),
                                   step=0.01, initial_value=start.stickiness)  # fmt: skip
            noise = gui.add_slider("Noise", min=0.0, max=max(0.5, start.noise), step=0.01,
                                   initial_value=start.noise)  # fmt: skip
            run = gui.add_button("Re-densify")
            name = gui.add_text("Export as", initial_value="groom-edited.usd")
            save = gui.add_button("Export")
            status = gui.add_markdown("")

        def busy(work) -> None:  # one at a time; the buttons say so
            run.disabled = save.disabled = True
            try:
                status.content = work()
            except GroomfitError as e:
                status.content = f"**Not done**: {e}"
            finally:
                run.disabled = save.disabled = False

        def redo() -> str:
            t0 = time.perf_counter()
            settings = RefineSettings(int(wisps.value), float(stick.value), float(noise.value))
            n = self.redensify(settings, progress=lambda m: setattr(status, "content", m))
            return f"{n} strands in {time.perf_counter() - t0:.0f} s (not saved: Export)"

        def write() -> str:
            status.content = "writing..."
            return f"wrote {self.export(name.value.strip())}"

        run.on_click(lambda _e: busy(redo))
        save.on_click(lambda _e: busy(write))


def _thumbnail(image: np.ndarray, size: int = 256) -> np.ndarray:
    import cv2

    h, w = image.shape[:2]
    f = min(1.0, size / max(h, w))
    if f == 1.0:
        return image
    return cv2.resize(image, (round(w * f), round(h * f)), interpolation=cv2.INTER_AREA)


def serve(scene: ViewScene, *, host: str = "127.0.0.1", port: int = 8080,
          max_strands: int = DEFAULT_MAX_STRANDS, color: str = "direction",
          draw: str = "points"):  # fmt: skip
    """Start the viewer on ``host:port``; returns the :class:`Viewer` (its
    ``server`` runs in background threads until ``server.stop()``)."""
    import viser

    check_port(host, port)
    with _quiet():
        server = viser.ViserServer(host=host, port=port, label="groomfit", verbose=False)
    if server.get_port() != port:  # taken between the check and the bind
        stop(server)
        raise GroomfitError(f"port {port} on {host} is in use; pass --port")
    try:
        return Viewer(server, scene, max_strands, color, gui=True, draw=draw)
    except BaseException:
        stop(server)
        raise


def scene_html(
    scene: ViewScene,
    *,
    max_strands: int = DEFAULT_MAX_STRANDS,
    color: str = "direction",
    draw: str = "points",
) -> str:
    """The scene as one self-contained HTML page (viser's embedded player:
    no server, opens from disk)."""
    import viser

    with _quiet():
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        Viewer(server, scene, max_strands, color, gui=False, draw=draw)
        return server.scene.as_html()
    finally:
        stop(server)


def _quiet():
    """viser prints a banner on start and a line on stop; groomfit prints its own."""
    return contextlib.redirect_stdout(io.StringIO())


def stop(server) -> None:
    """Stop a viser server quietly."""
    with _quiet():  # viser's stop() joins its server thread, which prints the line
        server.stop()
