"""The live meshcat server: a subprocess bound to 127.0.0.1, and the ZeroMQ link to it.

:class:`MeshcatServer` runs meshcat's own ``meshcat.servers.zmqserver`` in its own process
group with tornado's ``listen`` pinned to the loopback interface (meshcat binds ZeroMQ to
127.0.0.1 but lets tornado listen on every interface); :class:`ZmqLink` sends it the
recorded scene commands with timeouts instead of blocking forever.
"""

from __future__ import annotations

import collections
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence

import zmq

__all__ = ["MeshcatServer", "ZmqLink", "shutdown", "stop_process"]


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


class ZmqLink:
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


class MeshcatServer:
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
        stop_process(self.proc, timeout)
        for th in self._threads:
            th.join(timeout)


def stop_process(proc: subprocess.Popen, timeout: float = 5.0) -> None:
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


def shutdown(server: MeshcatServer | None, link: ZmqLink | None) -> None:
    """Close the link and stop the server (either may be None)."""
    if link is not None:
        link.close()
    if server is not None:
        server.stop()


