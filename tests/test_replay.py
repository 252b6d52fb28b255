"""meshcat replay: scene building, the static page and the live server, in a real browser.

The browser tests drive Debian's Chromium (/usr/bin/chromium) headless through
playwright with a fresh profile; they never download a browser. Screenshots are kept in
the test's tmp_path (and copied to $APRMPC_SCREENSHOT_DIR when that is set).
"""

from __future__ import annotations

import io
import os
import shutil
import socket
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

import aprmpc
from aprmpc import RunRecord

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--disable-quic",
]
VIEWPORT = {"width": 800, "height": 600}
LABEL = "run"
ROBOT_PATH = ["meshcat", "replay", LABEL, "robot"]
PATHS_PATH = ["meshcat", "replay", LABEL, "paths"]

needs_chromium = pytest.mark.skipif(
    not CHROMIUM.is_file(),
    reason=f"{CHROMIUM} not found: install Debian's chromium (apt-get install chromium)",
)


# --------------------------------------------------------------------------- records
def make_record(robot, T: float = 2.0, Ts: float = 0.01, lag: float = 0.15,
                controller: str = "test") -> RunRecord:
    """q following a sine around the home pose (0.5 Hz), the actual motion lagging and
    sagging below the reference, so the two end-effector paths separate."""
    t = np.arange(round(T / Ts)) * Ts
    nq = robot.nq
    amp = np.linspace(0.8, 0.5, nq)
    w = 2 * np.pi * 0.5
    q_ref = robot.q_home + amp * np.sin(w * t)[:, None]
    sag = 0.15 * np.r_[0.0, np.ones(nq - 1)] * (1 - np.exp(-t / 0.3))[:, None]
    q = robot.q_home + 0.9 * amp * np.sin(w * (t[:, None] - lag)) + sag
    v = np.gradient(q, Ts, axis=0)
    n = len(t)
    zeros = np.zeros((n, nq))
    u = 50 * np.sin(w * t)[:, None] * np.ones(nq)
    return RunRecord(
        t=t, x=np.hstack([q, v]), x_true=np.hstack([q, v]), u=u, u_applied=u.copy(),
        q_ref=q_ref, v_ref=np.gradient(q_ref, Ts, axis=0), a_ref=zeros, disturbance=zeros,
        step_time=np.full(n, 1e-3), qp_status=np.zeros(n, int), qp_iter=np.zeros(n, int),
        fallback=np.zeros(n, bool), pred_error=np.full(n, np.nan),
        pred_error_nominal=np.full(n, np.nan),
        meta={"robot": robot.name, "controller": controller, "scenario": "sine"},
    )


@pytest.fixture(scope="module")
def arm():
    return aprmpc.load_robot("three_link")


@pytest.fixture(scope="module")
def record(arm):
    return make_record(arm)


# --------------------------------------------------------------------------- no browser
def test_scene_and_static_page_are_self_contained(arm, record, tmp_path):
    from aprmpc.viz.replay import Replay

    replay = Replay(arm, record, labels=[LABEL])
    html = replay.static_html()
    assert html.startswith("<!DOCTYPE html>")
    assert "MeshCat.Viewer" in html and "handle_command_bytearray" in html
    low = html.lower()
    assert "<script src" not in low and "<link" not in low  # nothing loaded from outside
    assert "viewer.connect" not in html  # no websocket in the static page
    assert len(html) > 500_000  # meshcat's viewer script is inlined
    path = replay.write_html(tmp_path / "out" / "page.html")
    assert path.read_text(encoding="utf-8") == html
    assert sorted(p.name for p in path.parent.iterdir()) == ["page.html"]
    replay.close()  # nothing to stop: harmless


def test_replay_options_and_validation(arm, record):
    from aprmpc.viz.replay import Replay

    assert Replay(arm, record).duration == pytest.approx(1.99)
    assert Replay(arm, record, speed=2.0).duration == pytest.approx(0.995)
    two = Replay(arm, [record, make_record(arm, lag=0.3)], labels=["a/b", "a/b"])
    assert two.labels == ["a_b", "a_b_2"]  # usable, distinct scene-tree names
    ghost = Replay(arm, [record, record], layout="ghost")
    assert ghost.labels == ["test", "test_2"]
    with pytest.raises(ValueError, match="speed"):
        Replay(arm, record, speed=0)
    with pytest.raises(ValueError, match="labels"):
        Replay(arm, [record], labels=["a", "b"])
    with pytest.raises(ValueError, match="layout"):
        Replay(arm, record, layout="grid")
    with pytest.raises(ValueError, match="at least one"):
        Replay(arm, [])
    ur5_like = make_record(aprmpc.load_robot("ur5"))
    with pytest.raises(ValueError, match="nq=3"):
        Replay(arm, ur5_like)


def test_multi_material_collada_is_split():
    """meshcat drops the parts of multi-material .dae meshes (the UR5's): each such
    geometry is split into one geometry per material."""
    from aprmpc.viz.geometry import COLLADA_NS as _COLLADA_NS
    from aprmpc.viz.geometry import split_multi_material_dae as _split_multi_material_dae

    ur5 = aprmpc.load_robot("ur5")
    dae = Path(ur5.visual_model.geometryObjects[1].meshPath)  # shoulder.dae
    text = dae.read_text()
    out = _split_multi_material_dae(text)
    ns = {"c": _COLLADA_NS}

    def count(xml):
        root = ET.fromstring(xml.encode())
        geoms = root.findall(".//c:library_geometries/c:geometry", ns)
        prims = [len(g.findall("c:mesh/c:triangles", ns)) for g in geoms]
        return prims, len(root.findall(".//c:instance_geometry", ns))

    before, inst_before = count(text)
    after, inst_after = count(out)
    assert max(before) > 1
    assert max(after) == 1 and sum(after) == sum(before)
    assert inst_after == sum(after) > inst_before
    # One-material files are untouched.
    panda = aprmpc.load_robot("panda")
    link1 = next(g for g in panda.visual_model.geometryObjects if "link1" in g.name)
    plain = Path(link1.meshPath).read_text()
    assert _split_multi_material_dae(plain) == plain


# --------------------------------------------------------------------------- browser
@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.is_file():
        pytest.skip(f"{CHROMIUM} not found: install Debian's chromium (apt-get install "
                    "chromium)")
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="python playwright not installed (pip install playwright)"
    )
    with sync_api.sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page(browser):
    """A fresh context (own profile state) whose requests may only be file: or data:, or
    go to 127.0.0.1 (the live server); anything else is recorded and aborted."""
    context = browser.new_context(viewport=VIEWPORT)
    outside: list[str] = []

    def gate(route):
        url = route.request.url
        if url.startswith(("file:", "data:", "blob:", "http://127.0.0.1:", "ws://127.0.0.1:")):
            route.continue_()
        else:
            outside.append(url)
            route.abort()

    context.route("**/*", gate)
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.outside_requests = outside
    pg.page_errors = errors
    try:
        yield pg
    finally:
        context.close()


JS_NODE = """(path) => { let n = viewer.scene_tree;
  for (const p of path) { n = n.children[p]; if (!n) return null; } return n; }"""


def node_js(path) -> str:
    return f"({JS_NODE})({path!r})"


def next_frames(page, n: int = 2) -> None:
    page.evaluate(
        """(n) => new Promise(done => { let k = 0;
             const f = () => (++k >= n ? done() : requestAnimationFrame(f));
             requestAnimationFrame(f); })""", n)


def screenshot(page, path: Path) -> np.ndarray:
    from PIL import Image

    data = page.screenshot(path=str(path))
    out_dir = os.environ.get("APRMPC_SCREENSHOT_DIR")
    if out_dir:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        shutil.copy(path, Path(out_dir) / path.name)
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB")).astype(int)


def non_background(img: np.ndarray, tol: int = 30) -> np.ndarray:
    """Pixels that differ from the background colour (taken at the top-left corner;
    meshcat's GUI button sits at the top right)."""
    bg = img[3, 3]
    return np.abs(img - bg).sum(axis=2) > tol


def changed(a: np.ndarray, b: np.ndarray, tol: int = 30) -> np.ndarray:
    return np.abs(a - b).sum(axis=2) > tol


def robot_box(page, pad: int = 40) -> tuple[slice, slice]:
    """Screen rectangle around the arm: its geometry origins and link tips projected
    with the page's camera."""
    box = page.evaluate(
        """([path, pad]) => {
          let n = viewer.scene_tree; for (const p of path) n = n.children[p];
          const cam = viewer.camera, V = cam.position.constructor;
          const w = viewer.renderer.domElement.clientWidth;
          const h = viewer.renderer.domElement.clientHeight;
          let x0 = 1e9, y0 = 1e9, x1 = -1e9, y1 = -1e9;
          n.object.updateMatrixWorld(true);
          n.object.traverse(o => {
            if (!o.isMesh) return;
            o.geometry.computeBoundingBox();
            const b = o.geometry.boundingBox;
            for (const x of [b.min.x, b.max.x]) for (const y of [b.min.y, b.max.y])
              for (const z of [b.min.z, b.max.z]) {
                const p = new V(x, y, z).applyMatrix4(o.matrixWorld).project(cam);
                const u = (p.x + 1) / 2 * w, v = (1 - p.y) / 2 * h;
                x0 = Math.min(x0, u); x1 = Math.max(x1, u);
                y0 = Math.min(y0, v); y1 = Math.max(y1, v);
              }
          });
          return [x0 - pad, y0 - pad, x1 + pad, y1 + pad].map(Math.round);
        }""", [ROBOT_PATH, pad])
    x0, y0, x1, y1 = box
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, VIEWPORT["width"]), min(y1, VIEWPORT["height"])
    assert x1 - x0 > 50 and y1 - y0 > 50, f"the arm projects to a tiny box {box}"
    return slice(y0, y1), slice(x0, x1)


def set_visible(page, path, visible: bool) -> None:
    page.evaluate(f"{node_js(path)}.object.visible = {str(visible).lower()}; "
                  "viewer.set_dirty();")
    next_frames(page)


def check_robot_and_paths_drawn(page, tmp_path: Path, tag: str) -> None:
    """The arm and both end-effector paths are on screen, in their colours."""
    page.evaluate("viewer.animator.pause(); viewer.animator.seek(0.5);")
    next_frames(page)
    full = screenshot(page, tmp_path / f"{tag}_full.png")
    rows, cols = robot_box(page)
    region = non_background(full)[rows, cols]
    assert region.sum() > 3000, f"only {region.sum()} non-background pixels where the arm is"

    set_visible(page, ROBOT_PATH, False)
    no_robot = screenshot(page, tmp_path / f"{tag}_no_robot.png")
    set_visible(page, ROBOT_PATH, True)
    arm_px = changed(full, no_robot)
    assert arm_px.sum() > 3000, f"hiding the arm changes only {arm_px.sum()} pixels"
    assert arm_px[rows, cols].sum() > 0.9 * arm_px.sum()  # ... and they are in its box

    for name, colour in (("reference", "green"), ("actual", "red")):
        set_visible(page, [*PATHS_PATH, name], False)
        without = screenshot(page, tmp_path / f"{tag}_no_{name}.png")
        set_visible(page, [*PATHS_PATH, name], True)
        px = changed(full, without)
        assert px.sum() > 400, f"the {name} path covers only {px.sum()} pixels"
        r, g, b = full[px].mean(axis=0)
        if colour == "green":
            assert g > r + 20 and g > b + 20, (name, r, g, b)
        else:
            assert r > g + 60 and r > b + 60, (name, r, g, b)


@pytest.mark.browser
@needs_chromium
def test_static_page_draws_and_animates_the_arm(arm, record, tmp_path, page):
    from aprmpc.viz.replay import Replay

    html = Replay(arm, record, labels=[LABEL]).write_html(tmp_path / "page.html")
    page.goto(html.resolve().as_uri())
    page.wait_for_selector("canvas", timeout=30_000)
    page.wait_for_function(
        "window.viewer && viewer.animator.actions.length > 0 && viewer.animator.playing",
        timeout=30_000)
    next_frames(page, 3)

    # Autoplay: the animation clock runs and the arm moves between two screenshots.
    t0 = page.evaluate("viewer.animator.time")
    first = screenshot(page, tmp_path / "static_t0.png")
    page.wait_for_timeout(600)
    second = screenshot(page, tmp_path / "static_t1.png")
    t1 = page.evaluate("viewer.animator.time")
    assert page.evaluate("viewer.animator.playing")
    assert t1 != t0
    rows, cols = robot_box(page, pad=60)
    moved = changed(first, second)[rows, cols].sum()
    assert moved > 500, f"only {moved} pixels changed between two frames of the replay"

    # Seeking shows the recorded poses: two instants, two different pictures.
    page.evaluate("viewer.animator.pause(); viewer.animator.seek(0.25);")
    next_frames(page)
    a = screenshot(page, tmp_path / "static_seek_a.png")
    page.evaluate("viewer.animator.seek(1.25);")
    next_frames(page)
    b = screenshot(page, tmp_path / "static_seek_b.png")
    assert changed(a, b).sum() > 1000

    check_robot_and_paths_drawn(page, tmp_path, "static")
    assert page.outside_requests == []  # opens offline
    assert page.page_errors == []


def _listeners(port: int) -> list[tuple[str, str]]:
    """(family, local address) of the TCP sockets listening on ``port``."""
    found = []
    for fam in ("tcp", "tcp6"):
        try:
            lines = Path(f"/proc/net/{fam}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            addr, hexport = fields[1].rsplit(":", 1)
            if fields[3] == "0A" and int(hexport, 16) == port:
                found.append((fam, addr))
    return found


def _children_of_this_process() -> list[tuple[int, str]]:
    kids = []
    me = os.getpid()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            if ppid == me:
                cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
                kids.append((int(entry.name), cmd))
        except (OSError, ValueError, IndexError):
            continue
    return kids


@pytest.mark.browser
@needs_chromium
def test_live_server_serves_scene_on_loopback_and_shuts_down(arm, record, tmp_path, page):
    from aprmpc.viz.replay import Replay

    replay = Replay(arm, record, labels=[LABEL])
    try:
        url = replay.serve()
        assert url.startswith("http://127.0.0.1:")
        assert replay.serve() == url  # idempotent
        port, pid = replay.port, replay.server_pid
        assert port and pid
        assert any(p == pid for p, _ in _children_of_this_process())
        # Bound to the loopback interface only.
        listeners = _listeners(port)
        assert listeners == [("tcp", "0100007F")], listeners

        page.goto(url)
        page.wait_for_selector("canvas", timeout=30_000)
        page.wait_for_function(
            f"window.viewer && {node_js([*ROBOT_PATH, 'link_3_0', '<object>'])} !== null "
            "&& viewer.animator.actions.length > 0", timeout=30_000)
        next_frames(page, 3)
        check_robot_and_paths_drawn(page, tmp_path, "live")
        assert page.outside_requests == []
    finally:
        replay.close()

    assert not replay.serving and replay.url is None
    replay.close()  # twice is fine
    # The server process has exited and was reaped: no child of ours is left.
    assert not Path(f"/proc/{pid}").exists()
    assert not [k for k in _children_of_this_process() if "meshcat" in k[1]]
    # Nothing accepts connections on its port any more.
    with socket.socket() as s:
        s.settimeout(2)
        assert s.connect_ex(("127.0.0.1", port)) != 0
    assert _listeners(port) == []


def test_serve_close_without_browser_leaves_nothing(arm, record):
    """The server starts and stops cleanly in a fresh interpreter that forgets to close:
    the finaliser still stops it at exit."""
    code = (
        "import sys, aprmpc, numpy as np\n"
        f"sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        "from test_replay import make_record\n"
        "from aprmpc.viz.replay import Replay\n"
        "arm = aprmpc.load_robot('three_link')\n"
        "r = Replay(arm, make_record(arm))\n"
        "r.serve()\n"
        "print('PID', r.server_pid, r.port, flush=True)\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    line = next(ln for ln in res.stdout.splitlines() if ln.startswith("PID"))
    _, pid, port = line.split()
    deadline = time.monotonic() + 10
    while Path(f"/proc/{pid}").exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not Path(f"/proc/{pid}").exists(), "the meshcat server outlived its parent"
    with socket.socket() as s:
        s.settimeout(2)
        assert s.connect_ex(("127.0.0.1", int(port))) != 0
