"""The examples run: the script writes its figure and replay page, the notebook executes
headless (nbclient + ipykernel) and its inline replay plays in a real browser."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_replay import CHROMIUM, browser  # noqa: F401  (the fixture)

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def test_example_script_compares_the_controllers(tmp_path):
    """examples/compare_aprmpc_mpc.py prints both controllers' metrics, writes the figure
    and a self-contained replay page."""
    res = subprocess.run([sys.executable, str(EXAMPLES / "compare_aprmpc_mpc.py"),
                          "--duration", "1.5", "--out", str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path,
                         stdin=subprocess.DEVNULL)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert any(ln.startswith("aprmpc ") for ln in lines)
    assert any(ln.startswith("mpc ") for ln in lines)
    png = (tmp_path / "out" / "comparison.png").read_bytes()
    assert png[:8] == PNG_SIGNATURE and len(png) > 20_000
    html = (tmp_path / "out" / "replay.html").read_text(encoding="utf-8")
    assert "MeshCat.Viewer" in html and "aprmpc vs mpc" in html


@pytest.fixture(scope="module")
def executed(tmp_path_factory):
    """The notebook, executed headless in a fresh kernel (2-s runs)."""
    nbformat = pytest.importorskip("nbformat", reason="pip install -e '.[examples]'")
    nbclient = pytest.importorskip("nbclient", reason="pip install -e '.[examples]'")
    pytest.importorskip("ipykernel", reason="pip install -e '.[examples]'")
    work = tmp_path_factory.mktemp("notebook")
    nb = nbformat.read(EXAMPLES / "compare_aprmpc_mpc.ipynb", as_version=4)
    old = os.environ.get("APRMPC_EXAMPLE_DURATION")
    os.environ["APRMPC_EXAMPLE_DURATION"] = "2"  # the kernel inherits the environment
    try:
        nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                resources={"metadata": {"path": str(work)}}).execute()
    finally:
        if old is None:
            os.environ.pop("APRMPC_EXAMPLE_DURATION")
        else:
            os.environ["APRMPC_EXAMPLE_DURATION"] = old
    return nb, work


def _outputs(nb):
    return [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]


def test_notebook_executes_without_errors(executed):
    """Every cell runs; the metrics are printed for both controllers, the figure is shown
    and the replay is displayed as HTML."""
    nb, work = executed
    outs = _outputs(nb)
    assert not [o for o in outs if o.output_type == "error"]
    text = "".join(o.get("text", "") for o in outs if o.output_type == "stream")
    assert "aprmpc: RMSE tail" in text and "mpc: RMSE tail" in text
    assert any("image/png" in o.get("data", {}) for o in outs)
    html = [o["data"]["text/html"] for o in outs if "text/html" in o.get("data", {})]
    assert len(html) == 1 and html[0].startswith("<iframe srcdoc=")
    assert "MeshCat.Viewer" in html[0]
    assert (work / "comparison.png").read_bytes()[:8] == PNG_SIGNATURE


def test_stored_notebook_has_no_outputs():
    """The notebook in the repository is stored clean (CI executes it)."""
    nbformat = pytest.importorskip("nbformat")
    nb = nbformat.read(EXAMPLES / "compare_aprmpc_mpc.ipynb", as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code")


@pytest.mark.browser
@pytest.mark.skipif(not CHROMIUM.is_file(), reason=f"{CHROMIUM} not found")
def test_inline_replay_plays_in_a_browser(executed, browser, tmp_path):  # noqa: F811
    """The notebook's inline replay (an iframe holding the static page), opened in headless
    Chromium, builds meshcat's scene with both arms and plays the animation."""
    nb, _ = executed
    html = next(o["data"]["text/html"] for o in _outputs(nb) if "text/html" in o.get("data", {}))
    page_file = tmp_path / "notebook_output.html"
    page_file.write_text(f"<!DOCTYPE html><html><body>{html}</body></html>", encoding="utf-8")
    context = browser.new_context(viewport={"width": 900, "height": 600})
    try:
        page = context.new_page()
        page.goto(page_file.resolve().as_uri())
        page.wait_for_selector("iframe", timeout=30_000)
        frame = next(f for f in page.frames if f is not page.main_frame)
        frame.wait_for_function(
            "window.viewer && viewer.animator.actions.length > 0 && viewer.animator.playing",
            timeout=60_000)
        runs = frame.evaluate("Object.keys(viewer.scene_tree.children.meshcat.children"
                              ".replay.children)")
        assert {"aprmpc", "mpc"} <= set(runs)
        t0 = frame.evaluate("viewer.animator.time")
        page.wait_for_timeout(500)
        assert frame.evaluate("viewer.animator.time") != t0
    finally:
        context.close()
