"""Geometry for the replay: path tubes, Collada files meshcat can draw, small helpers."""

from __future__ import annotations

import re
import warnings

import numpy as np

with warnings.catch_warnings():  # meshcat's package imports a deprecated pyzmq API
    warnings.simplefilter("ignore", DeprecationWarning)
    import meshcat.geometry as mg

__all__ = ["COLLADA_NS", "finite_rows", "is_bvh", "node_name", "split_multi_material_dae",
           "subsample", "translation", "tube"]


def translation(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def tube(points: np.ndarray, radius: float, sides: int = 8) -> mg.Geometry:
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


COLLADA_NS = "http://www.collada.org/2005/11/COLLADASchema"
COLLADA_PRIMITIVES = {f"{{{COLLADA_NS}}}{t}" for t in (
    "triangles", "polylist", "polygons", "lines", "linestrips", "trifans", "tristrips")}


def split_multi_material_dae(text: str) -> str:
    """Rewrite a Collada file so that every ``<geometry>`` has one primitive (material).

    meshcat 0.3.2 merges the meshes of a ``.dae`` into one geometry and drops the parts
    of any mesh that has several materials (meshcat-python issues #84, #152: the UR5
    shows with parts missing). Splitting such a geometry into one geometry per material,
    each instanced with the same material binding, draws every part in its colour.
    Files with one material per mesh (and unparsable ones) are returned unchanged.
    """
    import copy
    import xml.etree.ElementTree as ET

    ns = {"c": COLLADA_NS}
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
        prims = [c for c in mesh if c.tag in COLLADA_PRIMITIVES]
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
            for j, prim in enumerate([c for c in pmesh if c.tag in COLLADA_PRIMITIVES]):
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
            if child.tag != f"{{{COLLADA_NS}}}instance_geometry":
                continue
            url = child.get("url", "")
            if not url.startswith("#") or url[1:] not in split:
                continue
            parent.remove(child)
            for k, new_id in enumerate(split[url[1:]]):
                inst = copy.deepcopy(child)
                inst.set("url", "#" + new_id)
                parent.insert(pos + k, inst)
    ET.register_namespace("", COLLADA_NS)
    return ET.tostring(root, encoding="unicode")


def is_bvh(geometry) -> bool:
    """Whether ``geometry`` is a triangle mesh Pinocchio loaded (coal BVH model)."""
    try:
        import coal
    except ImportError:
        return False
    return isinstance(geometry, coal.BVHModelBase)


def node_name(label: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_.+-]+", "_", str(label)).strip("_")
    return name or "run"


def finite_rows(*arrays: np.ndarray) -> np.ndarray:
    ok = np.ones(len(arrays[0]), dtype=bool)
    for a in arrays:
        ok &= np.all(np.isfinite(a.reshape(len(a), -1)), axis=1)
    return ok


def subsample(n: int, max_count: int) -> np.ndarray:
    if n <= max_count:
        return np.arange(n)
    idx = np.unique(np.linspace(0, n - 1, max_count).round().astype(int))
    return idx
