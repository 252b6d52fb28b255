"""The replay as one self-contained HTML page, and as an iframe for Jupyter."""

from __future__ import annotations

import base64
import html
import json
import warnings
from pathlib import Path

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    import meshcat

__all__ = ["PAGE_BACKGROUND", "VIEWER_JS", "iframe", "static_page"]

PAGE_BACKGROUND = "#ffffff"  # shows through the canvas (meshcat's background is hidden)
VIEWER_JS = Path(meshcat.__file__).resolve().parent / "viewer" / "dist" / "main.min.js"


def static_page(title: str, payloads: list[bytes]) -> str:
    """A page that runs meshcat's viewer script (inlined) on the scene commands
    ``payloads`` (msgpack, in the order they were issued), offline."""
    js = VIEWER_JS.read_text(encoding="utf-8")
    if "</script" in js.lower():  # would end the inline script early
        raise RuntimeError(f"{VIEWER_JS} cannot be inlined in a <script> element")
    commands = ",\n".join(json.dumps(base64.b64encode(p).decode("ascii")) for p in payloads)
    return _PAGE.format(title=html.escape(title), mainminjs=js, commands=commands,
                        background=PAGE_BACKGROUND)


def iframe(page: str, height: int = 480) -> str:
    """``page`` inside an ``<iframe srcdoc=...>``, the form Jupyter shows inline."""
    return (f'<iframe srcdoc="{html.escape(page, quote=True)}" '
            f'style="width: 100%; height: {int(height)}px; border: none" '
            'sandbox="allow-scripts"></iframe>')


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
