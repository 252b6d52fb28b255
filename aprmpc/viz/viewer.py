"""Replay run records in meshcat: the arm, its reference and actual end-effector paths.

:class:`Replay` turns one or more :class:`~aprmpc.records.record.RunRecord` into a meshcat scene:

- the robot, drawn from its Pinocchio visual model (primitives for the three-link arm,
  the ``.dae``/``.stl`` meshes of example-robot-data for UR5 and Panda), one copy per
  record, side by side along ``y`` or superposed as semi-transparent ghosts;
- the reference end-effector path (from ``q_ref``) and the actual one (from the plant
  state) as two coloured tubes;
- a meshcat animation of the run, keyed at the record's sample times (subsampled to at
  most ``max_fps`` keys per second), played at real time times ``speed`` and looped.

The scene is built once, in memory. :meth:`Replay.static_html` packs it with meshcat's
viewer script into one self-contained page that opens offline; :meth:`Replay.serve`
starts meshcat's server (bound to 127.0.0.1 only) in a subprocess and pushes the scene to
it; :meth:`Replay.close` stops that server. meshcat is imported by this module only:
``import aprmpc`` stays free of it.
"""

from __future__ import annotations

import base64
import collections
import json
import math
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
import warnings
import weakref
import webbrowser
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin
import umsgpack
import zmq

with warnings.catch_warnings():  # meshcat's server module imports a deprecated pyzmq API
    warnings.simplefilter("ignore", DeprecationWarning)
    import meshcat
    import meshcat.geometry as mg
    from meshcat.animation import Animation

from ..model.robot import RobotModel
from ..records.record import RunRecord, _atomic_write

__all__ = ["Replay"]

# Colours (0xRRGGBB). The reference path is the same green for every record; the actual
# path of record i takes ACTUAL_COLORS[i].
REFERENCE_COLOR = 0x2CA02C
ACTUAL_COLORS = (0xD62728, 0x1F77B4, 0x9467BD, 0xFF7F0E, 0x8C564B, 0xE377C2, 0x17BECF)
PAGE_BACKGROUND = "#ffffff"  # shows through the canvas (meshcat's background is hidden)
GHOST_OPACITY = 0.35
REFERENCE_OPACITY = 0.45
GRID_COLOR = 0xC8C8C8

_VIEWER_JS = Path(meshcat.__file__).resolve().parent / "viewer" / "dist" / "main.min.js"

# The server subprocess: meshcat's own ``meshcat.servers.zmqserver`` with tornado's
# ``listen`` pinned to the loopback interface (meshcat binds ZeroMQ to 127.0.0.1 but lets
# tornado listen on every interface).
_SERVER_CODE = """
import sys
import tornado.web
_listen = tornado.web.Application.listen
def _listen_loopback(self, port, address=None, **kwargs):
    return _listen(self, port, "127.0.0.1", **kwargs)
tornado.web.Application.listen = _listen_loopback
from meshcat.servers.zmqserver import main
sys.argv = ["meshcat-server"]
main()
"""
_SERVER_START_TIMEOUT = 30.0  # s
_ZMQ_TIMEOUT_MS = 20_000


# --------------------------------------------------------------------------- scene log
class _SceneLog:
    """A stand-in for ``meshcat.visualizer.ViewerWindow`` that records the commands.

    Each command is kept as the three ZeroMQ frames meshcat's server expects
    (type, path, msgpack payload), in the order they were issued.
    """

    def __init__(self) -> None:
        self.frames: list[tuple[bytes, bytes, bytes]] = []

    def send(self, command) -> None:
        data = command.lower()
        self.frames.append(
            (data["type"].encode(), data["path"].encode(), umsgpack.packb(data))
        )


class _ZmqLink:
    """Request socket to a meshcat server, with timeouts instead of blocking forever."""

    def __init__(self, zmq_url: str) -> None:
        self.context = zmq.Context()
        self.socket = self.context.socket(zmq.REQ)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.RCVTIMEO, _ZMQ_TIMEOUT_MS)
        self.socket.setsockopt(zmq.SNDTIMEO, _ZMQ_TIMEOUT_MS)
        self.socket.connect(zmq_url)

    def send(self, frames: Sequence[bytes]) -> bytes:
        try:
            self.socket.send_multipart(list(frames))
            return self.socket.recv()
        except zmq.error.Again as exc:
            raise RuntimeError("the meshcat server did not answer within "
                               f"{_ZMQ_TIMEOUT_MS / 1000:.0f} s") from exc

    def close(self) -> None:
        self.socket.close(linger=0)
        self.context.term()


class _Server:
    """The meshcat server subprocess (its own process group) and the lines it prints."""

    def __init__(self) -> None:
        env = dict(os.environ)
        env["PYTHONUNBUFFERED"] = "1"
        self.proc = subprocess.Popen(
            [sys.executable, "-u", "-c", _SERVER_CODE],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=env,
            start_new_session=True,  # Ctrl-C in a terminal reaches us, not the server
        )
        self.pid = self.proc.pid
        self._lines: queue.Queue[str] = queue.Queue()
        self.log: collections.deque[str] = collections.deque(maxlen=50)
        self._threads = [
            threading.Thread(target=self._drain, args=(self.proc.stdout, True), daemon=True),
            threading.Thread(target=self._drain, args=(self.proc.stderr, False), daemon=True),
        ]
        for th in self._threads:
            th.start()
        try:
            self.zmq_url = self._expect("zmq_url=")
            self.web_url = self._expect("web_url=")
        except BaseException:
            self.stop()
            raise

    def _drain(self, stream, forward: bool) -> None:
        # Reading both pipes to the end keeps the server from blocking on a full pipe.
        for raw in iter(stream.readline, b""):
            line = raw.decode("utf-8", "replace").rstrip()
            self.log.append(line)
            if forward:
                self._lines.put(line)
        stream.close()

    def _expect(self, prefix: str) -> str:
        deadline = time.monotonic() + _SERVER_START_TIMEOUT
        while time.monotonic() < deadline:
            try:
                line = self._lines.get(timeout=0.1)
            except queue.Empty:
                if self.proc.poll() is not None and self._lines.empty():
                    for th in self._threads:
                        th.join(1.0)
                    raise RuntimeError(
                        f"the meshcat server exited with code {self.proc.returncode}: "
                        f"{' | '.join(self.log)}"
                    ) from None
                continue
            if line.startswith(prefix):
                return line[len(prefix):].strip()
        raise RuntimeError(
            f"the meshcat server printed no {prefix!r} line within "
            f"{_SERVER_START_TIMEOUT:.0f} s; its output: {' | '.join(self.log)}"
        )

    def stop(self, timeout: float = 5.0) -> None:
        _stop_process(self.proc, timeout)
        for th in self._threads:
            th.join(timeout)


def _stop_process(proc: subprocess.Popen, timeout: float = 5.0) -> None:
    """Terminate ``proc`` (and its process group), then kill it if it lingers; reap it."""
    if proc.poll() is None:
        for sig in (signal.SIGTERM, signal.SIGKILL):
            try:
                os.killpg(proc.pid, sig)  # the group we created with start_new_session
            except ProcessLookupError:
                break
            except PermissionError:
                proc.send_signal(sig)
            try:
                proc.wait(timeout)
                break
            except subprocess.TimeoutExpired:
                continue
    proc.wait()


def _shutdown(server: _Server | None, link: _ZmqLink | None) -> None:
    if link is not None:
        link.close()
    if server is not None:
        server.stop()


# --------------------------------------------------------------------------- geometry
def _translation(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def _tube(points: np.ndarray, radius: float, sides: int = 8) -> mg.Geometry:
    """A tube of ``radius`` along the polyline ``points`` (n, 3); a sphere if it has no
    length."""
    pts = np.asarray(points, dtype=float)
    if len(pts) > 1:
        keep = np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9]
        pts = pts[keep]
    if len(pts) < 2:
        return mg.Sphere(2.0 * radius)
    n = len(pts)
    seg = np.diff(pts, axis=0)
    seg /= np.linalg.norm(seg, axis=1, keepdims=True)
    tangents = np.empty_like(pts)
    tangents[0], tangents[-1] = seg[0], seg[-1]
    mid = seg[:-1] + seg[1:]  # zero where the path turns back on itself
    mid_norm = np.linalg.norm(mid, axis=1, keepdims=True)
    tangents[1:-1] = np.where(mid_norm > 1e-6, mid / np.maximum(mid_norm, 1e-12), seg[1:])
    # Parallel transport of a normal along the curve (no twist, no flips).
    normals = np.empty_like(pts)
    seed = np.eye(3)[int(np.argmin(np.abs(tangents[0])))]
    nrm = np.cross(tangents[0], seed)
    nrm /= np.linalg.norm(nrm)
    for i in range(n):
        t = tangents[i]
        nrm = nrm - np.dot(nrm, t) * t
        norm = np.linalg.norm(nrm)
        if norm < 1e-9:
            seed = np.eye(3)[int(np.argmin(np.abs(t)))]
            nrm = np.cross(t, seed)
            norm = np.linalg.norm(nrm)
        nrm = nrm / norm
        normals[i] = nrm
    binormals = np.cross(tangents, normals)
    theta = 2.0 * np.pi * np.arange(sides) / sides
    ring = np.cos(theta)[None, :, None] * normals[:, None, :] + \
        np.sin(theta)[None, :, None] * binormals[:, None, :]
    vertices = (pts[:, None, :] + radius * ring).reshape(-1, 3)
    i = np.arange(n - 1)[:, None]
    j = np.arange(sides)[None, :]
    a = i * sides + j
    b = i * sides + (j + 1) % sides
    c = a + sides
    d = b + sides
    faces = np.concatenate(
        [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    )
    return mg.TriangularMeshGeometry(vertices, faces)


_COLLADA_NS = "http://www.collada.org/2005/11/COLLADASchema"
_COLLADA_PRIMITIVES = {f"{{{_COLLADA_NS}}}{t}" for t in (
    "triangles", "polylist", "polygons", "lines", "linestrips", "trifans", "tristrips")}


def _split_multi_material_dae(text: str) -> str:
    """Rewrite a Collada file so that every ``<geometry>`` has one primitive (material).

    meshcat 0.3.2 merges the meshes of a ``.dae`` into one geometry and drops the parts
    of any mesh that has several materials (meshcat-python issues #84, #152: the UR5
    shows with parts missing). Splitting such a geometry into one geometry per material,
    each instanced with the same material binding, draws every part in its colour.
    Files with one material per mesh (and unparsable ones) are returned unchanged.
    """
    import copy
    import xml.etree.ElementTree as ET

    ns = {"c": _COLLADA_NS}
    try:
        root = ET.fromstring(text.encode("utf-8"))
    except ET.ParseError:
        return text
    lib = root.find("c:library_geometries", ns)
    if lib is None:
        return text
    split: dict[str, list[str]] = {}
    for index, geom in enumerate(list(lib)):
        mesh = geom.find("c:mesh", ns)
        gid = geom.get("id")
        if mesh is None or gid is None:
            continue
        prims = [c for c in mesh if c.tag in _COLLADA_PRIMITIVES]
        if len(prims) <= 1:
            continue
        parts = []
        for k in range(len(prims)):
            part = copy.deepcopy(geom)
            suffix = f"__part{k}"
            ids = {e.get("id") for e in part.iter() if e.get("id")}
            for e in part.iter():
                if e.get("id"):
                    e.set("id", e.get("id") + suffix)
                src = e.get("source")
                if src and src.startswith("#") and src[1:] in ids:
                    e.set("source", src + suffix)
            pmesh = part.find("c:mesh", ns)
            for j, prim in enumerate([c for c in pmesh if c.tag in _COLLADA_PRIMITIVES]):
                if j != k:
                    pmesh.remove(prim)
            parts.append(part)
        lib.remove(geom)
        for k, part in enumerate(parts):
            lib.insert(index + k, part)
        split[gid] = [p.get("id") for p in parts]
    if not split:
        return text
    for parent in root.iter():
        for pos, child in reversed(list(enumerate(list(parent)))):
            if child.tag != f"{{{_COLLADA_NS}}}instance_geometry":
                continue
            url = child.get("url", "")
            if not url.startswith("#") or url[1:] not in split:
                continue
            parent.remove(child)
            for k, new_id in enumerate(split[url[1:]]):
                inst = copy.deepcopy(child)
                inst.set("url", "#" + new_id)
                parent.insert(pos + k, inst)
    ET.register_namespace("", _COLLADA_NS)
    return ET.tostring(root, encoding="unicode")


def _is_bvh(geometry) -> bool:
    """Whether ``geometry`` is a triangle mesh Pinocchio loaded (coal BVH model)."""
    try:
        import coal
    except ImportError:
        return False
    return isinstance(geometry, coal.BVHModelBase)


def _node_name(label: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_.+-]+", "_", str(label)).strip("_")
    return name or "run"


def _finite_rows(*arrays: np.ndarray) -> np.ndarray:
    ok = np.ones(len(arrays[0]), dtype=bool)
    for a in arrays:
        ok &= np.all(np.isfinite(a.reshape(len(a), -1)), axis=1)
    return ok


def _subsample(n: int, max_count: int) -> np.ndarray:
    if n <= max_count:
        return np.arange(n)
    idx = np.unique(np.linspace(0, n - 1, max_count).round().astype(int))
    return idx


# --------------------------------------------------------------------------- replay
class Replay:
    """A meshcat replay of one or several run records of the same robot.

    Parameters
    ----------
    robot : RobotModel
        The robot the records were made with (``aprmpc.load_robot(record.meta["robot"])``).
        Its ``visual_model`` gives the drawing.
    records : RunRecord or list of RunRecord
        The runs to show. Several records are drawn side by side along ``y`` (or as
        ghosts, see ``layout``) and animated together.
    speed : float
        Playback speed: 1 is real time, 2 twice as fast.
    labels : list of str, optional
        Names of the runs in meshcat's scene tree (default: ``meta["controller"]``).
    layout : {"side", "ghost"}
        ``"side"``: one arm per record, offset by ``spacing`` along ``y``. ``"ghost"``:
        all arms at the same place, the records after the first drawn semi-transparent
        in the colour of their actual path.
    spacing : float, optional
        Offset between arms along ``y`` [m] (default: from the extent of the motion).
    max_fps : float
        Most animation keys per second of run time (three.js interpolates between them).
    loop : bool
        Loop the animation (otherwise it plays once and stays on the last frame).
    state : {"true", "measured"}
        Which joint positions are the "actual" motion: the true plant state ``x_true``
        (default; falls back to the measured ``x`` where it is not finite) or ``x``.
    grid : bool
        Draw a floor grid under the scene, at the height of the robot's base.
    path_radius : float, optional
        Radius of the reference path tube [m] (default: 1 % of the scene's radius); the
        actual path is a thinner tube inside it.

    The scene is built on construction; :meth:`static_html`/:meth:`write_html` need no
    server, :meth:`serve` starts one. Use as a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        robot: RobotModel,
        records: RunRecord | Sequence[RunRecord],
        speed: float = 1.0,
        labels: Sequence[str] | None = None,
        *,
        layout: str = "side",
        spacing: float | None = None,
        max_fps: float = 50.0,
        loop: bool = True,
        state: str = "true",
        grid: bool = True,
        path_radius: float | None = None,
    ) -> None:
        if isinstance(records, RunRecord):
            records = [records]
        records = list(records)
        if not records:
            raise ValueError("Replay needs at least one run record")
        for r in records:
            if not isinstance(r, RunRecord):
                raise TypeError(f"records must be RunRecord objects, got {type(r).__name__}")
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed must be a positive number, got {speed!r}")
        if not (math.isfinite(max_fps) and max_fps > 0):
            raise ValueError(f"max_fps must be a positive number, got {max_fps!r}")
        if layout not in ("side", "ghost"):
            raise ValueError(f"layout must be 'side' or 'ghost', got {layout!r}")
        if state not in ("true", "measured"):
            raise ValueError(f"state must be 'true' or 'measured', got {state!r}")
        if robot.visual_model is None:
            raise ValueError(f"robot {robot.name!r} has no visual model to draw")
        self.robot = robot
        self.records = records
        self.speed = float(speed)
        self.layout = layout
        self.loop = bool(loop)
        self.labels = self._make_labels(records, labels)
        self._state = state
        self._max_fps = float(max_fps)

        self._motions = [self._motion(r, i) for i, r in enumerate(records)]
        self._spacing = self._choose_spacing(spacing)
        self._offsets = [
            np.array([0.0, i * self._spacing if layout == "side" else 0.0, 0.0])
            for i in range(len(records))
        ]
        lo, hi = self._bounds()
        self._lo, self._hi = lo, hi
        self.center = 0.5 * (lo + hi)
        self.radius = max(0.5 * float(np.linalg.norm(hi - lo)), 0.3)
        self._path_radius = path_radius if path_radius is not None else 0.01 * self.radius

        self._log = _SceneLog()
        self._vis = meshcat.Visualizer(window=self._log)
        self._build_scene(grid)

        self._server: _Server | None = None
        self._link: _ZmqLink | None = None
        self._finalizer: weakref.finalize | None = None
        self.url: str | None = None

    # ------------------------------------------------------------------ preparation
    @staticmethod
    def _make_labels(records, labels) -> list[str]:
        if labels is not None:
            labels = [str(x) for x in labels]
            if len(labels) != len(records):
                raise ValueError(f"got {len(labels)} labels for {len(records)} records")
        else:
            labels = [str(r.meta.get("controller", f"run{i}")) for i, r in enumerate(records)]
        names, seen = [], collections.Counter()
        for lab in labels:
            name = _node_name(lab)
            seen[name] += 1
            names.append(name if seen[name] == 1 else f"{name}_{seen[name]}")
        return names

    def _motion(self, record: RunRecord, index: int) -> dict:
        """Sample times, joint positions and end-effector paths of one record."""
        nq = self.robot.nq
        t = np.asarray(record.t, dtype=float).reshape(-1)
        q_ref = np.asarray(record.q_ref, dtype=float)
        x = np.asarray(record.x, dtype=float)
        label = self.labels[index]
        if q_ref.ndim != 2 or q_ref.shape[1] != nq or x.ndim != 2 or x.shape[1] < nq:
            raise ValueError(
                f"record {label!r} has q_ref of shape {q_ref.shape} and x of shape "
                f"{x.shape}, which do not fit robot {self.robot.name!r} (nq={nq})"
            )
        if not (len(t) == len(q_ref) == len(x)) or len(t) == 0:
            raise ValueError(f"record {label!r} has t, q_ref and x of different lengths "
                             f"{len(t)}, {len(q_ref)}, {len(x)} (or none)")
        q = x[:, :nq]
        if self._state == "true":
            xt = np.asarray(record.x_true, dtype=float)
            if xt.shape[:1] == x.shape[:1] and xt.ndim == 2 and xt.shape[1] >= nq:
                qt = xt[:, :nq]
                good = np.all(np.isfinite(qt), axis=1)
                q = np.where(good[:, None], qt, q)
        ok = _finite_rows(t, q)
        if not ok.any():
            raise ValueError(f"record {label!r} has no sample with finite t and q")
        if np.any(np.diff(t[ok]) < 0):
            raise ValueError(f"record {label!r} has decreasing sample times")
        t_ok, q_ok = t[ok], q[ok]
        duration = float(t_ok[-1] - t_ok[0])
        n_keys = max(2, math.floor(duration * self._max_fps) + 1)
        keys = _subsample(len(t_ok), n_keys)
        ref_ok = _finite_rows(q_ref)
        path_idx = _subsample(int(ref_ok.sum()), 2000)
        ref_q = q_ref[ref_ok][path_idx]
        act_idx = _subsample(len(q_ok), 2000)
        ee_ref = np.array([self.robot.ee_position(qi) for qi in ref_q]).reshape(-1, 3)
        ee_act = np.array([self.robot.ee_position(qi) for qi in q_ok[act_idx]]).reshape(-1, 3)
        return {"time": t_ok[keys] - t_ok[0], "q": q_ok[keys], "ee_ref": ee_ref,
                "ee_act": ee_act}

    def _placements(self, q: np.ndarray, model, data, gmodel, gdata) -> list[np.ndarray]:
        pin.forwardKinematics(model, data, q)
        pin.updateGeometryPlacements(model, data, gmodel, gdata)
        return [gdata.oMg[i].homogeneous.copy() for i in range(gmodel.ngeoms)]

    def _choose_spacing(self, spacing: float | None) -> float:
        if spacing is not None:
            if not (math.isfinite(spacing) and spacing >= 0):
                raise ValueError(f"spacing must be a non-negative number, got {spacing!r}")
            return float(spacing)
        model = self.robot.model
        data = model.createData()
        ys = []
        for m in self._motions:
            for q in m["q"][:: max(1, len(m["q"]) // 50)]:
                pin.forwardKinematics(model, data, q)
                ys.extend(data.oMi[j].translation[1] for j in range(model.njoints))
            ys.extend(m["ee_ref"][:, 1])
            ys.extend(m["ee_act"][:, 1])
        width = float(np.ptp(ys)) if ys else 0.0
        reach = self._reach()
        return max(1.25 * width, 0.6 * reach, 0.5)

    def _reach(self) -> float:
        model = self.robot.model
        data = model.createData()
        pin.forwardKinematics(model, data, self.robot.q_home)
        pts = [data.oMi[j].translation for j in range(model.njoints)]
        return float(max(np.linalg.norm(p) for p in pts)) + 0.1

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        model = self.robot.model
        data = model.createData()
        pts = []
        for m, off in zip(self._motions, self._offsets, strict=True):
            for q in m["q"][:: max(1, len(m["q"]) // 50)]:
                pin.forwardKinematics(model, data, q)
                pts.extend(data.oMi[j].translation + off for j in range(model.njoints))
            pts.extend(m["ee_ref"] + off)
            pts.extend(m["ee_act"] + off)
        pts = np.asarray(pts)
        margin = 0.15
        return pts.min(axis=0) - margin, pts.max(axis=0) + margin

    # ------------------------------------------------------------------ scene
    def _build_scene(self, grid: bool) -> None:
        from pinocchio.visualize import MeshcatVisualizer
        from pinocchio.visualize.meshcat_visualizer import DaeMeshGeometry

        class _Loader(MeshcatVisualizer):
            def loadMeshFromFile(self, geometry_object):
                obj = super().loadMeshFromFile(geometry_object)
                if isinstance(obj, DaeMeshGeometry):
                    obj.dae_raw = _split_multi_material_dae(obj.dae_raw)
                return obj

        vis = self._vis
        # meshcat's gradient background is a texture some WebGL stacks draw black (headless
        # Chromium does): hide it, the transparent canvas shows the page's white instead.
        vis["/Background"].set_property("visible", False)
        # meshcat's own 20 m grid is replaced by one the size of the scene, at the height
        # of the robot's base (software WebGL also drops lines that pass behind the camera).
        vis["/Grid"].set_property("visible", False)
        vis["/Axes"].set_property("visible", False)
        self._set_camera()

        root = vis["replay"]
        root.set_transform(_translation(-self.center))
        if grid:
            root["floor"].set_object(self._floor_grid())
        model = self.robot.model
        gmodel = self.robot.visual_model
        anim = Animation(default_framerate=self.speed)  # key times are in seconds
        ref_drawn: list[np.ndarray] = []
        for i, (label, m, off) in enumerate(
            zip(self.labels, self._motions, self._offsets, strict=True)
        ):
            run = root[label]
            run.set_transform(_translation(off))
            ghost = self.layout == "ghost" and i > 0
            color = ACTUAL_COLORS[i % len(ACTUAL_COLORS)]
            # A ghost takes the colour of its run's actual path.
            ghost_rgba = np.array([(color >> 16) & 255, (color >> 8) & 255, color & 255,
                                   255 * GHOST_OPACITY]) / 255.0
            viz = _Loader(model, None, gmodel)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                viz.initViewer(viewer=run)
            viz.viewerVisualGroupName = "robot"
            scales = []
            for go in gmodel.geometryObjects:
                scale = np.r_[np.asarray(go.meshScale, float), 1.0]
                if ghost:
                    go = go.copy()
                    if go.meshPath and _is_bvh(go.geometry):
                        # meshcat ignores the material of a .dae: draw the triangles
                        # Pinocchio loaded instead (already scaled by meshScale).
                        go.meshPath = ""
                        scale = np.ones(4)
                    go.overrideMaterial = True
                    go.meshColor = ghost_rgba
                viz.loadViewerGeometryObject(go, pin.GeometryType.VISUAL)
                scales.append(np.diag(scale))
            data, gdata = model.createData(), gmodel.createData()
            names = [go.name for go in gmodel.geometryObjects]
            first = self._placements(m["q"][0], model, data, gmodel, gdata)
            for name, T, S in zip(names, first, scales, strict=True):
                run["robot"][name].set_transform(T @ S)
            for key, q in zip(m["time"], m["q"], strict=True):
                frame = anim.at_frame(run, float(key))
                for name, T in zip(names, self._placements(q, model, data, gmodel, gdata),
                                   strict=True):
                    frame["robot"][name].set_transform(T)
            # End-effector paths.
            same_ref = any(r.shape == m["ee_ref"].shape and np.allclose(r, m["ee_ref"])
                           for r in ref_drawn)
            if len(m["ee_ref"]) and not (self.layout == "ghost" and same_ref):
                # A translucent sleeve, so the actual path stays visible inside it
                # where the arm tracks well.
                run["paths"]["reference"].set_object(
                    _tube(m["ee_ref"], self._path_radius),
                    mg.MeshBasicMaterial(color=REFERENCE_COLOR, opacity=REFERENCE_OPACITY,
                                         depthWrite=False),
                )
                ref_drawn.append(m["ee_ref"])
            run["paths"]["actual"].set_object(
                _tube(m["ee_act"], 0.55 * self._path_radius),
                mg.MeshBasicMaterial(color=color),
            )
        repetitions = math.inf if self.loop else 1
        vis.set_animation(anim, play=True, repetitions=repetitions)

    def _floor_height(self) -> float:
        """Lowest point of the geometry fixed to the world (the robot's base) [m]."""
        z = 0.0
        for go in self.robot.visual_model.geometryObjects:
            if go.parentJoint != 0:
                continue
            try:
                go.geometry.computeLocalAABB()
                box = go.geometry.aabb_local
                lo, hi = np.asarray(box.min_), np.asarray(box.max_)
            except Exception:  # no coal AABB for this geometry: use its origin
                lo = hi = np.zeros(3)
            corners = np.array([[x, y, w] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                                for w in (lo[2], hi[2])])
            world = (go.placement.rotation @ corners.T).T + go.placement.translation
            z = min(z, float(world[:, 2].min()))
        return z

    def _floor_grid(self) -> mg.LineSegments:
        lo, hi = self._lo, self._hi
        size = float(max(hi[0] - lo[0], hi[1] - lo[1]))
        step = next((s for s in (0.05, 0.1, 0.25, 0.5, 1.0, 2.0) if size / s <= 24), 5.0)
        x0, x1 = step * math.floor(lo[0] / step), step * math.ceil(hi[0] / step)
        y0, y1 = step * math.floor(lo[1] / step), step * math.ceil(hi[1] / step)
        z = self._floor_height() - 1e-3
        xs = np.arange(x0, x1 + step / 2, step)
        ys = np.arange(y0, y1 + step / 2, step)
        segs = [[(x, y0, z), (x, y1, z)] for x in xs] + [[(x0, y, z), (x1, y, z)] for y in ys]
        pts = np.asarray(segs, dtype=np.float32).reshape(-1, 3).T
        return mg.LineSegments(mg.PointsGeometry(pts), mg.LineBasicMaterial(color=GRID_COLOR))

    def _set_camera(self) -> None:
        """Look at the scene centre (the world origin, the scene is shifted there) from
        the front-left and a little above, far enough to see the whole motion."""
        direction = np.array([0.55, -1.0, 0.45])
        direction /= np.linalg.norm(direction)
        fov = math.radians(75.0)  # meshcat's default vertical field of view
        distance = 1.1 * self.radius / math.tan(fov / 2)
        p = distance * direction  # scene coordinates (z up)
        # The camera sits in "/Cameras/default/rotated", which is the scene frame turned
        # by +90 deg about x (y up): scene (x, y, z) is (x, z, -y) there.
        cam = self._vis["/Cameras/default/rotated/<object>"]
        cam.set_property("position", [float(p[0]), float(p[2]), float(-p[1])])

    # ------------------------------------------------------------------ output
    @property
    def duration(self) -> float:
        """Length of the animation at ``speed`` [s]."""
        return max(float(m["time"][-1]) for m in self._motions) / self.speed

    def static_html(self) -> str:
        """A self-contained HTML page (meshcat's viewer script inlined) that shows the
        scene and plays the animation, offline."""
        js = _VIEWER_JS.read_text(encoding="utf-8")
        if "</script" in js.lower():  # would end the inline script early
            raise RuntimeError(f"{_VIEWER_JS} cannot be inlined in a <script> element")
        commands = ",\n".join(
            json.dumps(base64.b64encode(payload).decode("ascii"))
            for _, _, payload in self._log.frames
        )
        title = " vs ".join(self.labels)
        robot_name = _html_escape(self.robot.name)
        return _PAGE.format(
            title=_html_escape(f"aprmpc replay: {robot_name}: {title}"),
            mainminjs=js,
            commands=commands,
            background=PAGE_BACKGROUND,
        )

    def write_html(self, path: str | Path) -> Path:
        """Write :meth:`static_html` to ``path`` atomically; returns the path."""
        path = Path(path)
        html = self.static_html().encode("utf-8")
        _atomic_write(path, lambda fh: fh.write(html))
        return path

    # ------------------------------------------------------------------ live server
    def serve(self, open_browser: bool = False) -> str:
        """Start a meshcat server on 127.0.0.1, send it the scene, print and return the
        URL to open. Calling it again returns the same URL."""
        if self._server is not None:
            return self.url  # type: ignore[return-value]
        server = _Server()
        link = None
        try:
            link = _ZmqLink(server.zmq_url)
            for frames in self._log.frames:
                reply = link.send(frames)
                if reply != b"ok":
                    raise RuntimeError(f"the meshcat server refused a command: {reply!r}")
        except BaseException:
            _shutdown(server, link)
            raise
        self._server, self._link = server, link
        self._finalizer = weakref.finalize(self, _shutdown, server, link)
        self.url = server.web_url
        print(f"meshcat replay of {', '.join(self.labels)} at {self.url}", flush=True)
        if open_browser:
            webbrowser.open(self.url, new=2)
        return self.url

    @property
    def port(self) -> int | None:
        """TCP port of the live server's web page, None when not serving."""
        if self.url is None:
            return None
        m = re.match(r"^\w+://[^/:]+:(\d+)/", self.url)
        return int(m.group(1)) if m else None

    @property
    def server_pid(self) -> int | None:
        """Process id of the meshcat server subprocess, None when not serving."""
        return None if self._server is None else self._server.pid

    @property
    def serving(self) -> bool:
        return self._server is not None and self._server.proc.poll() is None

    def close(self) -> None:
        """Stop the live server (if any) and wait for its process to exit. Idempotent."""
        if self._finalizer is not None:
            self._finalizer()  # runs _shutdown once
            self._finalizer = None
        self._server = None
        self._link = None
        self.url = None

    def __enter__(self) -> Replay:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        where = f" serving at {self.url}" if self.url else ""
        return (f"<Replay of {self.robot.name!r}: {', '.join(self.labels)}, "
                f"{self.duration:.2f} s{where}>")


def _html_escape(s: str) -> str:
    return (s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
            .replace('"', "&quot;"))


# meshcat's static page (see meshcat.servers.zmqserver, "get_scene"), with the commands
# decoded synchronously, in the order they were issued, instead of through fetch().
_PAGE = """<!DOCTYPE html>
<html>
<head>
<meta charset="utf-8">
<title>{title}</title>
<style>
body {{ margin: 0; background: {background}; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
</style>
</head>
<body>
<div id="meshcat-pane"></div>
<script>
{mainminjs}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
(function () {{
  var commands = [
{commands}
  ];
  for (var i = 0; i < commands.length; i++) {{
    var bin = atob(commands[i]);
    var bytes = new Uint8Array(bin.length);
    for (var k = 0; k < bin.length; k++) {{ bytes[k] = bin.charCodeAt(k); }}
    viewer.handle_command_bytearray(bytes);
  }}
}})();
</script>
</body>
</html>
"""
