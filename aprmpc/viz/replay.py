"""Replay run records in meshcat: the arm, its reference and actual end-effector paths.

:class:`Replay` turns one or more :class:`~aprmpc.records.record.RunRecord` into a meshcat scene:

- the robot, drawn from its Pinocchio visual model (primitives for the three-link arm,
  the ``.dae``/``.stl`` meshes of example-robot-data for UR5 and Panda), one copy per
  record, side by side along ``y`` or superposed as semi-transparent ghosts;
- the reference end-effector path (from ``q_ref``) and the actual one (from the plant
  state) as two coloured tubes;
- a meshcat animation of the run, keyed at the record's sample times (subsampled to at
  most ``max_fps`` keys per second), played at real time times ``speed`` and looped.

The scene is built once, in memory (:mod:`aprmpc.viz.scene_log`). :meth:`Replay.static_html`
packs it with meshcat's viewer script into one self-contained page that opens offline
(:mod:`aprmpc.viz.page`; in Jupyter the replay shows inline as that page);
:meth:`Replay.serve` starts meshcat's server (bound to 127.0.0.1 only) in a subprocess
and pushes the scene to it (:mod:`aprmpc.viz.meshcat_server`); :meth:`Replay.close`
stops that server. Geometry helpers: :mod:`aprmpc.viz.geometry`. meshcat is imported by
these modules only: ``import aprmpc`` stays free of it.
"""

from __future__ import annotations

import collections
import math
import re
import warnings
import weakref
import webbrowser
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

with warnings.catch_warnings():  # meshcat's server module imports a deprecated pyzmq API
    warnings.simplefilter("ignore", DeprecationWarning)
    import meshcat
    import meshcat.geometry as mg
    from meshcat.animation import Animation

from ..model.robot import RobotModel
from ..records.atomic import write_text
from ..records.record import RunRecord
from .geometry import (
    finite_rows,
    is_bvh,
    node_name,
    split_multi_material_dae,
    subsample,
    translation,
    tube,
)
from .meshcat_server import MeshcatServer, ZmqLink, shutdown
from .page import iframe, static_page
from .scene_log import SceneLog

__all__ = ["Replay"]

# Colours (0xRRGGBB). The reference path is the same green for every record; the actual
# path of record i takes ACTUAL_COLORS[i].
REFERENCE_COLOR = 0x2CA02C
ACTUAL_COLORS = (0xD62728, 0x1F77B4, 0x9467BD, 0xFF7F0E, 0x8C564B, 0xE377C2, 0x17BECF)
GHOST_OPACITY = 0.35
REFERENCE_OPACITY = 0.45
GRID_COLOR = 0xC8C8C8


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

        self._log = SceneLog()
        self._vis = meshcat.Visualizer(window=self._log)
        self._build_scene(grid)

        self._server: MeshcatServer | None = None
        self._link: ZmqLink | None = None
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
            name = node_name(lab)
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
        ok = finite_rows(t, q)
        if not ok.any():
            raise ValueError(f"record {label!r} has no sample with finite t and q")
        if np.any(np.diff(t[ok]) < 0):
            raise ValueError(f"record {label!r} has decreasing sample times")
        t_ok, q_ok = t[ok], q[ok]
        duration = float(t_ok[-1] - t_ok[0])
        n_keys = max(2, math.floor(duration * self._max_fps) + 1)
        keys = subsample(len(t_ok), n_keys)
        ref_ok = finite_rows(q_ref)
        path_idx = subsample(int(ref_ok.sum()), 2000)
        ref_q = q_ref[ref_ok][path_idx]
        act_idx = subsample(len(q_ok), 2000)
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
                    obj.dae_raw = split_multi_material_dae(obj.dae_raw)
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
        root.set_transform(translation(-self.center))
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
            run.set_transform(translation(off))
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
                    if go.meshPath and is_bvh(go.geometry):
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
                    tube(m["ee_ref"], self._path_radius),
                    mg.MeshBasicMaterial(color=REFERENCE_COLOR, opacity=REFERENCE_OPACITY,
                                         depthWrite=False),
                )
                ref_drawn.append(m["ee_ref"])
            run["paths"]["actual"].set_object(
                tube(m["ee_act"], 0.55 * self._path_radius),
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
        title = f"aprmpc replay: {self.robot.name}: {' vs '.join(self.labels)}"
        return static_page(title, [payload for _, _, payload in self._log.frames])

    def write_html(self, path: str | Path) -> Path:
        """Write :meth:`static_html` to ``path`` atomically; returns the path."""
        return write_text(path, self.static_html())

    def _repr_html_(self) -> str:
        """Jupyter's inline display: the static page in an iframe (no server needed)."""
        return iframe(self.static_html())

    # ------------------------------------------------------------------ live server
    def serve(self, open_browser: bool = False) -> str:
        """Start a meshcat server on 127.0.0.1, send it the scene, print and return the
        URL to open. Calling it again returns the same URL."""
        if self._server is not None:
            return self.url  # type: ignore[return-value]
        server = MeshcatServer()
        link = None
        try:
            link = ZmqLink(server.zmq_url)
            for frames in self._log.frames:
                reply = link.send(frames)
                if reply != b"ok":
                    raise RuntimeError(f"the meshcat server refused a command: {reply!r}")
        except BaseException:
            shutdown(server, link)
            raise
        self._server, self._link = server, link
        self._finalizer = weakref.finalize(self, shutdown, server, link)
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
            self._finalizer()  # runs shutdown once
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


