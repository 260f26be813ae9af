"""The viewer's server: viser draws the Gaussians, the camera frustums and the regions in the browser.

viser serves its web client from its own wheel (no internet needed) on ``http://HOST:PORT/`` and
sends the scene over a websocket on the same port. The scene holds one splat node, the model
picked in the panel (``global`` or an edge's), so switching models replaces it.
"""

from __future__ import annotations

import errno
import socket
import threading
from collections.abc import Callable, Sequence

import numpy as np
import viser

from radiant._text import counted
from radiant.gaussians import PlyFormatError, load_ply
from radiant.view.content import ShownRegion, ViewContent, ViewerError
from radiant.view.splats import SplatArrays, drawable, splat_arrays

Log = Callable[[str], None]
MODEL_NODE = "/model"
CAMERAS_NODE = "/cameras"
REGIONS_NODE = "/regions"


def check_port(host: str, port: int) -> None:
    """ViewerError unless ``host:port`` can be listened on now. viser itself would silently move
    to the next free port, and the printed address would then be wrong. ``port`` 0 (any free one)
    still checks the host: viser would wait for ever on one that is not this machine's."""
    if not 0 <= port < 65536:
        raise ViewerError(f"--port {port}: a port is 1..65535 (or 0 for any free one)")
    try:
        family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
    except socket.gaierror as exc:
        raise ViewerError(f"--host {host}: not an address of this machine ({exc.strerror})") from None
    with socket.socket(family, kind, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server will: a closed port's TIME_WAIT is no obstacle
        try:
            s.bind(address)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise ViewerError(f"port {port} on {host} is in use by another program; pick another with --port "
                                  "(or --port 0 for any free one)") from None
            if exc.errno == errno.EACCES:
                raise ViewerError(f"port {port} on {host}: permission denied (ports below 1024 need root); "
                                  "pick another with --port") from None
            raise ViewerError(f"cannot listen on {host}:{port}: {exc.strerror}") from None


def _segments(region: ShownRegion) -> np.ndarray:
    """The region's rings as line segments [S, 2, 3]."""
    return np.concatenate([np.stack([ring[:-1], ring[1:]], axis=1) for ring in region.rings], axis=0)


def _legend(content: ViewContent) -> str:
    lines = [f"**{content.source.name}**" + (f" · scene `{content.scene}`" if content.scene else "")]
    for r in content.regions:
        devs = ", ".join(f"{d} ({n})" for d, (n, _) in r.devices.items())
        lines.append(f"- **{r.edge}**: {counted(r.cameras, 'camera')}: {devs}")
    unplanned = sum(c.edge is None for c in content.cameras)
    if unplanned and content.regions:
        lines.append(f"- grey: {unplanned} cameras no device trains on (held-out test views)")
    lines += [f"- note: {n}" for n in content.notes]
    return "\n".join(lines)


class Viewer:
    """A running viewer of one :class:`ViewContent`; :meth:`stop` ends it."""

    def __init__(self, server: viser.ViserServer, content: ViewContent, splats: dict[str, SplatArrays],
                 first: str | None = None) -> None:
        self.server = server
        self.content = content
        self.splats = splats
        self._lock = threading.Lock()
        self._splat_handle: viser.GaussianSplatHandle | None = None
        self.shown: str | None = None
        self.frustums: list[viser.CameraFrustumHandle] = []
        self.region_nodes: list[viser.SceneNodeHandle] = []
        self._draw(first or next(iter(content.models)))

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        host = self.server.get_host()
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{self.port}/"

    def show_model(self, label: str) -> None:
        """Draw model ``label`` (a key of ``content.models``) in place of the one shown."""
        if label not in self.splats:
            raise KeyError(f"no model {label!r} (models: {sorted(self.splats)})")
        with self._lock:
            if self._splat_handle is not None:
                self._splat_handle.remove()
                self._splat_handle = None
            s = self.splats[label]
            if len(s):
                self._splat_handle = self.server.scene.add_gaussian_splats(
                    MODEL_NODE, centers=s.centers, covariances=s.covariances, rgbs=s.rgbs, opacities=s.opacities)
            self.shown = label

    def stop(self) -> None:
        self.server.stop()

    # ------------------------------------------------------------------ drawing
    def _draw(self, first: str) -> None:
        c = self.content
        scene = self.server.scene
        scene.set_up_direction(np.asarray(c.up, dtype=np.float64))
        self.show_model(first)
        self._draw_cameras()
        for r in c.regions:
            if r.rings:
                self.region_nodes.append(scene.add_line_segments(
                    f"{REGIONS_NODE}/{r.edge}", _segments(r), r.colour, thickness=3.0, thickness_units="screen"))
                centre = np.mean(np.concatenate([ring[:-1] for ring in r.rings]), axis=0)
                self.region_nodes.append(scene.add_label(f"{REGIONS_NODE}/{r.edge}-label", r.edge, position=centre,
                                                         anchor="center-center"))
        self._place_initial_camera(first)
        self._draw_panel(first)

    def _draw_cameras(self) -> None:
        cams = self.content.cameras
        if not cams:
            return
        centres = np.stack([cam.position for cam in cams])
        span = float(np.linalg.norm(centres.max(0) - centres.min(0))) if len(cams) > 1 else 1.0
        # about a fifth of the typical spacing between cameras: neighbours stay apart
        scale = max(span / (5.0 * max(1.0, np.sqrt(len(cams)))), 1e-3)
        for k, cam in enumerate(cams):
            group = cam.edge or "unplanned"
            self.frustums.append(self.server.scene.add_camera_frustum(
                f"{CAMERAS_NODE}/{group}/{k:05d}", fov=cam.fov, aspect=cam.aspect, scale=scale,
                color=cam.colour, wxyz=cam.wxyz, position=cam.position, thickness=1.5, thickness_units="screen",
                cast_shadow=False, receive_shadow=False))

    def _place_initial_camera(self, shown: str) -> None:
        """Look at the middle of the model shown first (``--model``) from above and to one side, far
        enough to see the cameras."""
        up = np.asarray(self.content.up, dtype=np.float64)
        s = self.splats[shown]
        model = s.centers.astype(np.float64) if len(s) else np.zeros((1, 3))
        pts = np.concatenate([model] + ([np.stack([c.position for c in self.content.cameras])]
                                        if self.content.cameras else []))
        low, high = np.percentile(pts, 5, axis=0), np.percentile(pts, 95, axis=0)
        look_at = np.median(model, axis=0)
        size = max(float(np.linalg.norm(high - low)), 1e-3)
        side = np.cross(up, np.eye(3)[int(np.argmin(np.abs(up)))])
        side /= np.linalg.norm(side)
        self.server.initial_camera.look_at = look_at
        self.server.initial_camera.position = look_at + up * 1.0 * size - side * 0.7 * size
        self.server.initial_camera.up = up

    def _draw_panel(self, first: str) -> None:
        gui = self.server.gui
        labels = list(self.content.models)
        pick = gui.add_dropdown("Model", labels, initial_value=first,
                                hint="the run's global model, or one edge's model")
        pick.on_update(lambda _: self.show_model(str(pick.value)))
        if self.content.cameras:
            cams = gui.add_checkbox("Cameras", True, hint="frustums coloured by region, shaded by device")
            cams.on_update(lambda _: self._set_visible(self.frustums, cams.value))
        if self.content.regions:
            regions = gui.add_checkbox("Regions", True, hint="each edge's region on the ground")
            regions.on_update(lambda _: self._set_visible(self.region_nodes, regions.value))
        gui.add_markdown(_legend(self.content))

    @staticmethod
    def _set_visible(handles: Sequence[viser.SceneNodeHandle], visible: bool) -> None:
        for h in handles:
            h.visible = bool(visible)


def start_viewer(content: ViewContent, host: str = "127.0.0.1", port: int = 8080, log: Log = print,
                 model: str | None = None) -> Viewer:
    """Load every model of ``content``, start the server on ``host:port`` (0: any free port) and
    draw the scene, showing ``model`` (a label of ``content.models``; default the first).
    ViewerError for an unreadable model, an unknown label or a port that cannot be used."""
    if model is not None and model not in content.models:
        raise ViewerError(f"no model {model!r} in {content.source} (models: {', '.join(content.models)})")
    splats: dict[str, SplatArrays] = {}
    for label, path in content.models.items():
        try:
            gaussians = load_ply(path)
        except PlyFormatError as exc:
            raise ViewerError(str(exc)) from None
        splats[label], dropped = drawable(splat_arrays(gaussians))
        log(f"{label}: {len(gaussians)} Gaussians from {path}"
            + (f"; {dropped} left out, too large to draw (a variance above float16's range)" if dropped else ""))
    check_port(host, port)
    server = viser.ViserServer(host=host, port=port, label="Radiant", verbose=False)
    if port and server.get_port() != port:  # another program took the port after our check
        server.stop()
        raise ViewerError(f"port {port} on {host} was taken while the viewer started; pick another with --port")
    try:
        return Viewer(server, content, splats, first=model)
    except BaseException:
        server.stop()
        raise
