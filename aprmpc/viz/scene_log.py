"""A meshcat scene recorded as the commands that build it, for a page or a server."""

from __future__ import annotations

import umsgpack

__all__ = ["SceneLog"]


class SceneLog:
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


