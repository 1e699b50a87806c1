"""The operator console's web server: a viser page over a :class:`ConsoleSession`.

viser serves its own web client (3D scene, GUI widgets) over one HTTP port and a websocket on
the same port. The page shows the live twin (every visible MuJoCo geom as a viser mesh, parented
to its body's frame, the frames updated from ``MjData`` at ``update_hz``), planned paths as line
segments, detected fruit as frames, the LiDAR map and occupancy voxels as point clouds; the GUI
panel holds the mission state and prompts, the wrist camera with detection overlays, the
localisation on a top-down map, and the controls (buttons, and W/A/S/D/Q/E held on the
keyboard). viser has no keyboard events: the proxy in front of it adds a small script to the
page, which posts key down/up to ``/api/key`` (docs/console.md).

Access: viser listens on 127.0.0.1 on a free port and a :class:`TokenProxy` listens on the
address asked for. Bound to a loopback address it needs no token; bound anywhere else every HTTP
request and websocket upgrade must carry the session token (``?token=...`` once, then the
``locoharv_token`` cookie that answer sets); anything else gets 403.
"""

from __future__ import annotations

import asyncio
import functools
import hmac
import ipaddress
import json
import logging
import math
import secrets
import socket
import threading
import time
from collections.abc import Callable
from typing import Any
from urllib.parse import parse_qs, urlsplit

import mujoco
import numpy as np
from numpy.typing import NDArray
from PIL import Image, ImageDraw

from locoharv.console.session import ConsoleSession, Snapshot

__all__ = ["ConsoleServer", "TokenProxy", "free_port", "geom_mesh", "is_loopback"]

logger = logging.getLogger(__name__)

TOKEN_COOKIE = "locoharv_token"
# Geoms in these groups and above are collision-only in the twin's models [-].
_HIDDEN_GROUP = 3
# A plane of size 0 is infinite in MuJoCo; drawn this large [m].
_PLANE_HALF_EXTENT_M = 15.0
# A height field is drawn with at most this many vertices per side [-].
_HFIELD_MAX_SIDE = 160
# Bodies that moved less than this since their last update are not re-sent [m], [-].
_MOVED_M = 1e-3
_TURNED = 1e-4
_MAP_PX = 360
_MAX_POINTS = 60_000


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (``127.0.0.0/8``, ``::1``, ``localhost``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


# ----------------------------------------------------------------------------- geometry


def _grid_faces(rows: int, cols: int) -> NDArray[np.int32]:
    """Two triangles per cell of a rows × cols vertex grid (row-major), (2(r-1)(c-1), 3)."""
    i, j = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    a = (i * cols + j).ravel()
    b, c, d = a + 1, a + cols, a + cols + 1
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.int32)


def geom_mesh(
    model: mujoco.MjModel, geom: int
) -> tuple[NDArray[np.float64], NDArray[np.int32]] | None:
    """Vertices (n, 3) [m] and triangles (f, 3) of ``geom`` in its own frame; None for a type
    the console does not draw."""
    import trimesh

    t = int(model.geom_type[geom])
    size = np.asarray(model.geom_size[geom], dtype=float)
    G = mujoco.mjtGeom
    mesh: Any
    if t == G.mjGEOM_PLANE:
        hx = size[0] if size[0] > 0 else _PLANE_HALF_EXTENT_M
        hy = size[1] if size[1] > 0 else _PLANE_HALF_EXTENT_M
        v = np.array([[-hx, -hy, 0.0], [hx, -hy, 0.0], [hx, hy, 0.0], [-hx, hy, 0.0]])
        return v, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)
    if t == G.mjGEOM_HFIELD:
        h = int(model.geom_dataid[geom])
        rows, cols = int(model.hfield_nrow[h]), int(model.hfield_ncol[h])
        rx, ry, top, _ = (float(x) for x in model.hfield_size[h])
        adr = int(model.hfield_adr[h])
        z = np.asarray(model.hfield_data[adr : adr + rows * cols]).reshape(rows, cols)
        step = max(1, math.ceil(max(rows, cols) / _HFIELD_MAX_SIDE))
        z = z[::step, ::step]
        r, c = z.shape
        ys, xs = np.meshgrid(np.linspace(-ry, ry, r), np.linspace(-rx, rx, c), indexing="ij")
        v = np.stack([xs.ravel(), ys.ravel(), top * z.ravel()], axis=1)
        return v, _grid_faces(r, c)
    if t == G.mjGEOM_SPHERE:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    elif t == G.mjGEOM_ELLIPSOID:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        mesh.apply_scale(size[:3])
    elif t == G.mjGEOM_CAPSULE:
        mesh = trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=[12, 12])
    elif t == G.mjGEOM_CYLINDER:
        mesh = trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=16)
    elif t == G.mjGEOM_BOX:
        mesh = trimesh.creation.box(extents=2 * size[:3])
    elif t == G.mjGEOM_MESH:
        m = int(model.geom_dataid[geom])
        va, vn = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
        fa, fn = int(model.mesh_faceadr[m]), int(model.mesh_facenum[m])
        return (
            np.asarray(model.mesh_vert[va : va + vn], dtype=float),
            np.asarray(model.mesh_face[fa : fa + fn], dtype=np.int32),
        )
    else:
        return None
    return np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.faces, dtype=np.int32)


def _geom_rgba(model: mujoco.MjModel, geom: int) -> NDArray[np.float64]:
    mat = int(model.geom_matid[geom])
    rgba = model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[geom]
    return np.asarray(rgba, dtype=float)


# ------------------------------------------------------------------------------ images


def top_down_map(session: ConsoleSession, snap: Snapshot) -> NDArray[np.uint8]:
    """The localisation on a top-down map, (px, px, 3): occupied voxels (grey), LiDAR map
    points (light grey), fruit (orange), the true base (green) and the LiDAR pose (blue)."""
    occ = session.occupancy
    x0, y0 = float(occ.origin[0]), float(occ.origin[1])
    extent = float(max(occ.size_m[0], occ.size_m[1]))
    scale = _MAP_PX / extent  # [px/m]
    img = Image.new("RGB", (_MAP_PX, _MAP_PX), (250, 250, 247))
    draw = ImageDraw.Draw(img)

    def px(x: float, y: float) -> tuple[float, float]:
        return (x - x0) * scale, _MAP_PX - (y - y0) * scale

    for points, color in ((snap.map_points, (200, 200, 200)), (snap.voxels, (110, 110, 110))):
        if len(points):
            uv = np.column_stack(
                [(points[:, 0] - x0) * scale, _MAP_PX - (points[:, 1] - y0) * scale]
            ).astype(int)
            keep = ((uv >= 0) & (uv < _MAP_PX)).all(axis=1)
            arr = np.asarray(img)
            arr = arr.copy()
            arr[uv[keep, 1], uv[keep, 0]] = color
            img = Image.fromarray(arr)
            draw = ImageDraw.Draw(img)
    for f in snap.fruit_W:
        u, v = px(f[0], f[1])
        draw.ellipse((u - 3, v - 3, u + 3, v + 3), fill=(235, 130, 30))
    for X, color in ((snap.X_WB, (40, 160, 60)), (snap.X_map_B, (40, 90, 220))):
        x, y = float(X[0, 3]), float(X[1, 3])
        yaw = math.atan2(float(X[1, 0]), float(X[0, 0]))
        tip = px(x + 0.45 * math.cos(yaw), y + 0.45 * math.sin(yaw))
        left = px(x + 0.2 * math.cos(yaw + 2.5), y + 0.2 * math.sin(yaw + 2.5))
        right = px(x + 0.2 * math.cos(yaw - 2.5), y + 0.2 * math.sin(yaw - 2.5))
        draw.polygon([tip, left, right], outline=color, width=2)
    draw.text((6, 4), "green: truth  blue: LiDAR odometry", fill=(60, 60, 60))
    return np.asarray(img, dtype=np.uint8)


# ------------------------------------------------------------------------------- proxy

# The page's keyboard: viser has no key events, so the proxy adds this script to the page it
# serves. It posts W/A/S/D/Q/E down/up (refreshed every 0.25 s while held), space, h and g to
# KEY_PATH, one request after another (so an up never overtakes its down), ignores keys typed
# into inputs and with Ctrl/Alt/Meta, and releases everything when the page loses focus.
KEY_PATH = "/api/key"
KEY_SCRIPT = """<script>(() => {
  const DRIVE = new Set(["w", "a", "s", "d", "q", "e"]), PRESS = new Set([" ", "h", "g"]);
  const held = new Set();
  let chain = Promise.resolve();
  const send = (action, key) => {
    chain = chain.then(() => fetch("@KEY_PATH@", {
      method: "POST", credentials: "same-origin", keepalive: true,
      headers: {"Content-Type": "application/json"},
      body: JSON.stringify({action: action, key: key}),
    })).catch(() => {});
  };
  const typing = (t) => !!t && (t.isContentEditable ||
    ["INPUT", "TEXTAREA", "SELECT"].includes(t.tagName));
  window.addEventListener("keydown", (e) => {
    if (e.ctrlKey || e.altKey || e.metaKey || typing(e.target)) return;
    const k = (e.key || "").toLowerCase();
    if (!DRIVE.has(k) && !PRESS.has(k)) return;
    // The console's, not the 3D view's (viser moves its camera with W/A/S/D/Q/E).
    e.preventDefault();
    e.stopImmediatePropagation();
    if (DRIVE.has(k)) {
      if (!held.has(k)) { held.add(k); send("down", k); }
    } else if (!e.repeat) {
      if (k === " ") held.clear();
      send("down", k);
    }
  }, true);
  window.addEventListener("keyup", (e) => {
    const k = (e.key || "").toLowerCase();
    if (held.delete(k)) {
      e.stopImmediatePropagation();
      send("up", k);
    }
  }, true);
  const releaseAll = () => { if (held.size) { held.clear(); send("release", ""); } };
  window.addEventListener("blur", releaseAll);
  document.addEventListener("visibilitychange", () => { if (document.hidden) releaseAll(); });
  setInterval(() => held.forEach((k) => send("down", k)), 250);
})();</script>""".replace("@KEY_PATH@", KEY_PATH)
# A key request's body is a small JSON object [bytes].
_MAX_KEY_BODY = 256

KeyHandler = Callable[[str, str], bool]


class _Request:
    """One HTTP request head: request line, target, path and headers (lower-case names)."""

    def __init__(self, head: bytes) -> None:
        self.lines = head.decode("latin-1").split("\r\n")
        parts = self.lines[0].split(" ")
        self.method = parts[0].upper() if parts else ""
        self.target = parts[1] if len(parts) >= 2 else "/"
        self.path = urlsplit(self.target).path
        self.headers: dict[str, str] = {}
        for line in self.lines[1:]:
            name, sep, value = line.partition(":")
            if sep:
                self.headers[name.strip().lower()] = value.strip()

    def forwarded(self, drop: tuple[str, ...] = ()) -> bytes:
        """The head as sent upstream: ``Connection: close``, without the ``drop`` headers."""
        drop = ("connection", *drop)
        kept = [
            ln for ln in self.lines[1:] if ln and ln.split(":", 1)[0].strip().lower() not in drop
        ]
        return "\r\n".join([self.lines[0], *kept, "Connection: close", "", ""]).encode("latin-1")


class TokenProxy:
    """The console's front door: a reverse proxy for viser's HTTP and websocket port, which
    checks the token, serves the keyboard endpoint and adds the keyboard script to the page.

    Every connection carries one request. With a ``token`` (off loopback) the request head must
    hold it as ``?token=`` or in the ``locoharv_token`` cookie, else the answer is 403 and the
    connection closes; a request carrying an ``Origin`` other than its own ``Host`` (another
    site's page) gets 403 too. ``POST /api/key`` (JSON ``{"action": "down" | "up" |
    "release", "key": "w"}``, ``Content-Type: application/json``) goes to ``on_key`` and is
    answered 204 (400 for a key or action it refuses). Any other plain request is sent upstream
    with ``Connection: close`` and its answer comes back with ``Connection: close`` (so no
    second, unchecked request rides on it), plus the cookie when the token came in the query;
    the page itself (``GET /``) is fetched uncompressed and gets :data:`KEY_SCRIPT`. A websocket
    upgrade is piped both ways once checked.

    Args:
        host: address to listen on.
        port: port to listen on.
        upstream_port: viser's port on 127.0.0.1.
        token: the secret; None: no token needed (loopback).
        on_key: ``on_key(action, key) -> accepted``, called in the proxy's thread.
    """

    def __init__(
        self,
        host: str,
        port: int,
        upstream_port: int,
        token: str | None,
        on_key: KeyHandler | None = None,
    ) -> None:
        self.host, self.port, self.upstream_port, self.token = host, port, upstream_port, token
        self.on_key = on_key
        self._loop = asyncio.new_event_loop()
        self._server: asyncio.Server | None = None
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)
        self.refused = 0

    def start(self) -> None:
        """Listen (returns once bound)."""
        self._thread.start()
        future = asyncio.run_coroutine_threadsafe(
            asyncio.start_server(self._handle, self.host, self.port), self._loop
        )
        self._server = future.result(10.0)

    def stop(self) -> None:
        """Stop listening and end the loop."""

        async def close() -> None:
            if self._server is not None:
                self._server.close()
            # End the open connections' pipes inside the loop, not at its garbage collection.
            tasks = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

        asyncio.run_coroutine_threadsafe(close(), self._loop).result(5.0)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5.0)
        if not self._thread.is_alive():
            self._loop.close()

    def _authorised(self, request: _Request) -> tuple[bool, bool]:
        """(token valid or none needed, it came in the query)."""
        if self.token is None:
            return True, False
        query = parse_qs(urlsplit(request.target).query).get("token", [""])[0]
        if query and hmac.compare_digest(query.encode(), self.token.encode()):
            return True, True
        for part in request.headers.get("cookie", "").split(";"):
            name, _, value = part.strip().partition("=")
            if name == TOKEN_COOKIE and hmac.compare_digest(value.encode(), self.token.encode()):
                return True, False
        return False, False

    @staticmethod
    def _same_origin(request: _Request) -> bool:
        """No ``Origin`` (not a script's request), or one naming this very host and port."""
        origin = request.headers.get("origin")
        if origin is None:
            return True
        return urlsplit(origin).netloc.lower() == request.headers.get("host", "").lower()

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 10.0)
        except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, TimeoutError):
            writer.close()
            return
        request = _Request(head)
        ok, via_query = self._authorised(request)
        try:
            if not ok:
                self.refused += 1
                await self._answer(
                    writer, "403 Forbidden", b"403 forbidden: this console needs its token\n"
                )
            elif not self._same_origin(request):
                self.refused += 1
                await self._answer(writer, "403 Forbidden", b"403 forbidden: cross-origin\n")
            elif request.path == KEY_PATH:
                await self._key(request, reader, writer)
            elif request.headers.get("upgrade", "").lower() == "websocket":
                await self._websocket(head, reader, writer)
            else:
                await self._forward(request, writer, via_query)
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            writer.close()

    @staticmethod
    async def _answer(
        writer: asyncio.StreamWriter, status: str, body: bytes = b"", extra: str = ""
    ) -> None:
        writer.write(
            f"HTTP/1.1 {status}\r\nContent-Type: text/plain\r\nConnection: close\r\n{extra}"
            f"Content-Length: {len(body)}\r\n\r\n".encode("latin-1")
            + body
        )
        await writer.drain()

    async def _key(
        self, request: _Request, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        if request.method != "POST":
            await self._answer(writer, "405 Method Not Allowed", b"POST only\n", "Allow: POST\r\n")
            return
        # JSON only: another site's page cannot send it without a CORS preflight, never answered.
        if request.headers.get("content-type", "").split(";")[0].strip() != "application/json":
            await self._answer(writer, "415 Unsupported Media Type", b"application/json only\n")
            return
        try:
            length = int(request.headers.get("content-length", "0"))
        except ValueError:
            length = -1
        if not 0 < length <= _MAX_KEY_BODY:
            await self._answer(writer, "400 Bad Request", b"bad Content-Length\n")
            return
        body = await asyncio.wait_for(reader.readexactly(length), 10.0)
        try:
            message = json.loads(body)
            action, key = str(message["action"]), str(message.get("key", ""))
        except (ValueError, KeyError, TypeError):
            await self._answer(writer, "400 Bad Request", b"expected {action, key}\n")
            return
        accepted = self.on_key is not None and self.on_key(action, key)
        if accepted:
            await self._answer(writer, "204 No Content")
        else:
            await self._answer(writer, "400 Bad Request", f"refused: {action} {key!r}\n".encode())

    async def _upstream(self) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
        return await asyncio.open_connection("127.0.0.1", self.upstream_port)

    async def _websocket(
        self, head: bytes, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        up_reader, up_writer = await self._upstream()
        up_writer.write(head)
        await up_writer.drain()
        await asyncio.gather(
            self._pipe(reader, up_writer), self._pipe(up_reader, writer), return_exceptions=True
        )

    async def _forward(
        self, request: _Request, writer: asyncio.StreamWriter, via_query: bool
    ) -> None:
        page = request.method == "GET" and request.path in ("/", "/index.html")
        up_reader, up_writer = await self._upstream()
        try:
            # The page uncompressed, so the keyboard script can go in.
            up_writer.write(request.forwarded(("accept-encoding",) if page else ()))
            await up_writer.drain()
            answer = await up_reader.readuntil(b"\r\n\r\n")
            a_lines = answer.decode("latin-1").split("\r\n")
            length = None
            out = [a_lines[0]]
            for ln in a_lines[1:]:
                name = ln.split(":", 1)[0].strip().lower()
                if not ln or name == "connection":
                    continue
                if name == "content-length":
                    length = int(ln.split(":", 1)[1])
                    continue
                out.append(ln)
            if request.method == "HEAD":
                body = b""
                out.append(f"Content-Length: {length or 0}")
            elif length is not None:
                body = await up_reader.readexactly(length)
            else:
                chunks = []
                while chunk := await up_reader.read(65536):
                    chunks.append(chunk)
                body = b"".join(chunks)
            if page and a_lines[0].split(" ")[1:2] == ["200"] and b"</head>" in body:
                body = body.replace(b"</head>", KEY_SCRIPT.encode() + b"</head>", 1)
            if request.method != "HEAD":
                out.append(f"Content-Length: {len(body)}")
            out.append("Connection: close")
            if via_query:
                out.append(
                    f"Set-Cookie: {TOKEN_COOKIE}={self.token}; Path=/; HttpOnly; SameSite=Strict"
                )
            writer.write("\r\n".join([*out, "", ""]).encode("latin-1") + body)
            await writer.drain()
        finally:
            up_writer.close()

    @staticmethod
    async def _pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while chunk := await reader.read(65536):
                writer.write(chunk)
                await writer.drain()
        finally:
            writer.close()


# ------------------------------------------------------------------------------ server


def _refuse_share(verbose: bool = True) -> None:
    logger.warning("console: a client asked for a share URL; refused (the console stays local)")


class ConsoleServer:
    """The console page for one session (module docstring).

    Args:
        session: the twin behind the page (started by :meth:`start`).
        host: address to serve on (loopback: no token).
        port: port to serve on.
        token: the access token off loopback; None: a fresh random one.
        update_hz: how often the page is updated [Hz].
    """

    def __init__(
        self,
        session: ConsoleSession,
        host: str = "127.0.0.1",
        port: int = 8080,
        token: str | None = None,
        update_hz: float = 10.0,
    ) -> None:
        self.session = session
        self.host, self.port = host, port
        self.public = not is_loopback(host)
        self.token = (token or secrets.token_urlsafe(24)) if self.public else None
        self.update_hz = update_hz
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None
        self._proxy: TokenProxy | None = None
        self.server: Any = None
        self._frames: dict[int, Any] = {}
        self._sent: dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
        self._paths: Any = None
        self._detected: list[Any] = []

    @property
    def url(self) -> str:
        """The page's address (with the token when one is needed)."""
        shown = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        query = f"/?token={self.token}" if self.token else "/"
        return f"http://{shown}:{self.port}{query}"

    def start(self) -> None:
        """Start the session, viser (and the proxy off loopback) and the update thread."""
        try:
            import viser
        except ImportError as exc:
            from locoharv.errors import LocoHarvError

            raise LocoHarvError("the console needs viser: pip install 'locoharv[console]'") from exc
        self.session.start()
        self.session.wait_ready()
        self.server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
        # viser takes the next port if that one was taken meanwhile: ask which it has.
        upstream = int(self.server.get_port())
        self._proxy = TokenProxy(self.host, self.port, upstream, self.token, self._on_key)
        self._proxy.start()
        # viser's share button tunnels the page through an outside relay: never for the console,
        # whatever a client asks (the handler looks the method up when a request comes in).
        self.server.gui.configure_theme(control_width="large", show_share_button=False)
        self.server.request_share_url = _refuse_share
        self._build_scene()
        self._build_gui()
        self._thread = threading.Thread(target=self._update_loop, name="console-ui", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop everything this server started."""
        self._closed.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self._proxy is not None:
            self._proxy.stop()
        if self.server is not None:
            self.server.stop()
        self.session.close()

    # ------------------------------------------------------------------ scene
    def _build_scene(self) -> None:
        model = self.session.world.model
        scene = self.server.scene
        snap = self.session.snapshot()
        assert snap is not None
        scene.set_up_direction("+z")
        p = snap.X_WB[:3, 3]
        self.server.initial_camera.position = (p[0] - 2.8, p[1] - 2.8, p[2] + 2.2)
        self.server.initial_camera.look_at = (p[0] + 0.8, p[1], p[2])
        bodies: dict[int, list[int]] = {}
        for g in range(model.ngeom):
            rgba = _geom_rgba(model, g)
            if rgba[3] <= 0.01 or int(model.geom_group[g]) >= _HIDDEN_GROUP:
                continue
            bodies.setdefault(int(model.geom_bodyid[g]), []).append(g)
        for b, geoms in bodies.items():
            frame = scene.add_frame(
                f"/twin/body{b}",
                show_axes=False,
                position=snap.body_pos[b],
                wxyz=snap.body_quat[b],
            )
            static = int(model.body_weldid[b]) == 0 and int(model.body_mocapid[b]) < 0
            if not static:
                self._frames[b] = frame
                self._sent[b] = (snap.body_pos[b].copy(), snap.body_quat[b].copy())
            for g in geoms:
                mesh = geom_mesh(model, g)
                if mesh is None:
                    continue
                rgba = _geom_rgba(model, g)
                scene.add_mesh_simple(
                    f"/twin/body{b}/geom{g}",
                    mesh[0],
                    mesh[1],
                    color=tuple(int(255 * c) for c in rgba[:3]),
                    opacity=None if rgba[3] > 0.99 else float(rgba[3]),
                    position=np.asarray(model.geom_pos[g], dtype=float),
                    wxyz=np.asarray(model.geom_quat[g], dtype=float),
                    cast_shadow=False,
                    receive_shadow=False,
                )

    # -------------------------------------------------------------------- GUI
    def _build_gui(self) -> None:
        gui = self.server.gui
        session = self.session
        snap = session.snapshot()
        assert snap is not None
        self._status = gui.add_markdown("**mission**: starting")
        self._prompt = gui.add_markdown("")
        with gui.add_folder("mission"):
            names = session.fruit_names
            choices = tuple(names) or ("none",)
            default = names[session.default_fruit()] if names else choices[0]
            self._fruit = gui.add_dropdown("fruit", choices, initial_value=default)
            self._button("harvest", lambda _: self._harvest())
            self._buttons("", {"abort": lambda: session.abort(), "reset": lambda: session.reset()})
            self._buttons(
                "prompt",
                {"re-run (H)": lambda: session.key("h"), "give up (G)": lambda: session.key("g")},
            )
        blank = np.zeros((48, 64, 3), np.uint8)
        self._camera_image = gui.add_image(
            snap.camera if snap.camera is not None else blank, label="wrist camera", format="jpeg"
        )
        self._map_image = gui.add_image(
            top_down_map(session, snap), label="localisation (top-down)", format="png"
        )
        with gui.add_folder("drive"):
            gui.add_markdown(
                "Hold **W A S D** (walk) or **Q E** (turn) on the keyboard, release to stop; "
                "a button drives until *stop*."
            )
            for row in (
                (("↺ Q", "q"), ("↑ W", "w"), ("↻ E", "e")),
                (("← A", "a"), ("↓ S", "s"), ("→ D", "d")),
            ):
                self._buttons("", {label: functools.partial(session.key, k) for label, k in row})
            self._button("stop (space)", functools.partial(self._key, " "))
        self._log = gui.add_markdown("")

    def _key(self, key: str, _event: Any = None) -> None:
        self.session.key(key)

    def _on_key(self, action: str, key: str) -> bool:
        """A keyboard event from the page's script (the proxy's thread)."""
        session = self.session
        if action == "down":
            return session.key_down(key)
        if action == "up":
            return session.key_up(key)
        if action == "release":
            session.release_keys()
            return True
        return False

    def _button(self, label: str, callback: Callable[[Any], None]) -> None:
        self.server.gui.add_button(label).on_click(callback)

    def _buttons(self, label: str, actions: dict[str, Callable[[], Any]]) -> None:
        """A row of buttons (a viser button group), each running its action."""
        group = self.server.gui.add_button_group(label, tuple(actions))
        group.on_click(lambda event: actions[event.target.value]())

    def _harvest(self) -> None:
        names = self.session.fruit_names
        if self._fruit.value in names:
            self.session.harvest(names.index(self._fruit.value))

    # ----------------------------------------------------------------- update
    def _update_loop(self) -> None:
        period = 1.0 / self.update_hz
        last_version, last_camera, last_slow = -1, -1.0, -math.inf
        while not self._closed.is_set():
            t0 = time.monotonic()
            snap = self.session.snapshot()
            if snap is not None and snap.version != last_version:
                last_version = snap.version
                try:
                    slow = t0 - last_slow >= 1.0
                    self._update(snap, snap.camera_time != last_camera, slow)
                    last_camera = snap.camera_time
                    if slow:
                        last_slow = t0
                except Exception:
                    logger.exception("console: page update failed")
            self._closed.wait(max(0.0, period - (time.monotonic() - t0)))

    def _update(self, snap: Snapshot, camera: bool, slow: bool) -> None:
        scene = self.server.scene
        with self.server.atomic():
            for b, frame in self._frames.items():
                pos, quat = snap.body_pos[b], snap.body_quat[b]
                old_pos, old_quat = self._sent[b]
                if (
                    float(np.abs(pos - old_pos).max()) > _MOVED_M
                    or float(np.abs(quat - old_quat).max()) > _TURNED
                ):
                    frame.position = pos
                    frame.wxyz = quat
                    self._sent[b] = (pos.copy(), quat.copy())
            self._status.content = self._status_text(snap)
            self._prompt.content = f"**operator prompt**: {snap.prompt}" if snap.prompt else ""
            self._log.content = "\n".join(
                f"- `{e['time']:7.2f} s` {e['state']} · {e['event']}: {e['message']}"
                for e in snap.log
            )
        if camera and snap.camera is not None:
            self._camera_image.image = snap.camera
        if slow:
            self._map_image.image = top_down_map(self.session, snap)
            self._update_clouds(scene, snap)

    def _update_clouds(self, scene: Any, snap: Snapshot) -> None:
        points = snap.map_points
        if len(points) > _MAX_POINTS:
            points = points[:: math.ceil(len(points) / _MAX_POINTS)]
        if len(points):
            scene.add_point_cloud(
                "/lidar/map", points.astype(np.float32), colors=(120, 170, 230), point_size=0.02
            )
        voxels = snap.voxels
        if len(voxels):
            # The ground's voxels hide everything else: only what stands above it.
            terrain = self.session.world.terrain
            res = self.session.config.occupancy_resolution_m
            ground = np.array([terrain.height_at(float(x), float(y)) for x, y in voxels[:, :2]])
            voxels = voxels[voxels[:, 2] > ground + 1.5 * res]
        if len(voxels):
            scene.add_point_cloud(
                "/lidar/voxels",
                voxels.astype(np.float32),
                colors=(230, 80, 80),
                point_size=0.5 * res,
                point_shape="square",
            )
        if self._paths is not None:
            self._paths.remove()
            self._paths = None
        if len(snap.paths):
            self._paths = scene.add_line_segments(
                "/plan/paths", snap.paths.astype(np.float32), colors=(250, 210, 30), thickness=0.01
            )
        for handle in self._detected[len(snap.detected_W) :]:
            handle.remove()
        del self._detected[len(snap.detected_W) :]
        for k, X in enumerate(snap.detected_W):
            wxyz = np.zeros(4)
            mujoco.mju_mat2Quat(wxyz, np.ascontiguousarray(X[:3, :3]).ravel())
            handle = scene.add_frame(
                f"/detected/fruit{k}",
                position=X[:3, 3],
                wxyz=wxyz,
                axes_length=0.08,
                axes_radius=0.004,
            )
            if k < len(self._detected):
                self._detected[k] = handle
            else:
                self._detected.append(handle)

    @staticmethod
    def _status_text(snap: Snapshot) -> str:
        x, y = float(snap.X_WB[0, 3]), float(snap.X_WB[1, 3])
        yaw = math.degrees(math.atan2(float(snap.X_WB[1, 0]), float(snap.X_WB[0, 0])))
        lx, ly = float(snap.X_map_B[0, 3]), float(snap.X_map_B[1, 3])
        lines = [
            f"**mission**: {snap.status} · state **{snap.state}** · t = {snap.time:.1f} s"
            + (" (the twin waits: drive or harvest to run it)" if snap.status == "paused" else ""),
            f"**base (truth)**: x = {x:.3f} m, y = {y:.3f} m, yaw = {yaw:.1f}°",
            f"**base (LiDAR)**: x = {lx:.3f} m, y = {ly:.3f} m",
        ]
        if snap.outcome:
            lines.append(f"**outcome**: {snap.outcome}")
        return "\n\n".join(lines)
