"""A Foxglove WebSocket server streaming the live estimate (``foxglove-sdk``; the ``[ros]`` extra).

Foxglove connects to ``ws://HOST:PORT`` (127.0.0.1:8765 by default: only this machine) and sees
the channel ``/arenaloc/pose`` (``foxglove.PoseInFrame``, frame ``world``: x, y and the heading as
a rotation about z). :meth:`FoxgloveServer.publish_pose` sends one estimate to every subscribed
client; with none subscribed it costs little, so a live loop may call it at every row.
"""

from __future__ import annotations

import math
from typing import Any

from ..errors import ArenalocError

POSE_CHANNEL = "/arenaloc/pose"
WORLD_FRAME = "world"
DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765


def parse_host_port(text: str | None) -> tuple[str, int]:
    """``"HOST:PORT"``, ``":PORT"``, ``"HOST"`` or None -> ``(host, port)``, defaulting to 127.0.0.1:8765."""
    if not text:
        return DEFAULT_HOST, DEFAULT_PORT
    host, sep, port = text.rpartition(":")
    if not sep:
        return text, DEFAULT_PORT
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ArenalocError(f"--foxglove {text!r}: expected HOST:PORT with a port 0-65535")
    return host or DEFAULT_HOST, int(port)


def pose_message(t_s: float, x_m: float, y_m: float, yaw_rad: float) -> Any:
    """The ``foxglove.PoseInFrame`` of one planar pose at ``t_s`` seconds."""
    from foxglove.messages import Pose, PoseInFrame, Quaternion, Timestamp, Vector3

    sec = math.floor(t_s)
    return PoseInFrame(timestamp=Timestamp(sec=int(sec), nsec=int(round((t_s - sec) * 1e9)) % 1_000_000_000),
                       frame_id=WORLD_FRAME,
                       pose=Pose(position=Vector3(x=float(x_m), y=float(y_m), z=0.0),
                                 orientation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw_rad / 2), w=math.cos(yaw_rad / 2))))


class FoxgloveServer:
    """A running Foxglove WebSocket server with the pose channel; stop it with :meth:`close` (or ``with``).

    Parameters
    ----------
    host, port : str, int
        Where to listen (port 0: any free port, see :attr:`port`).
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> None:
        try:
            import foxglove
            from foxglove.channels import PoseInFrameChannel
        except ImportError:  # pragma: no cover - the [ros] extra is in dev
            raise ArenalocError("--foxglove needs the 'foxglove-sdk' package: pip install 'arenaloc[ros]'") from None
        # A context of its own: two servers in one process do not share channels.
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name="arenaloc", host=host, port=port, context=self._context)
        except Exception as exc:  # noqa: BLE001 - an address in use, a bad host: one line
            raise ArenalocError(f"--foxglove {host}:{port}: cannot listen ({exc})") from None
        self._pose = PoseInFrameChannel(POSE_CHANNEL, context=self._context)

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return int(self._server.port)

    def publish_pose(self, t_s: float, x_m: float, y_m: float, yaw_rad: float) -> None:
        """Send one pose estimate (log time ``t_s``) to every client subscribed to ``/arenaloc/pose``."""
        self._pose.log(pose_message(t_s, x_m, y_m, yaw_rad), log_time=int(round(t_s * 1e9)))

    def close(self) -> None:
        """Stop the server (clients are disconnected)."""
        self._server.stop()

    def __enter__(self) -> FoxgloveServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
