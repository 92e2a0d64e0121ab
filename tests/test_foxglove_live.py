"""The Foxglove WebSocket server: a loopback client subscribes to the pose channel and receives the pose."""

from __future__ import annotations

import asyncio
import json
import struct

import pytest

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")

from arenaloc.errors import ArenalocError  # noqa: E402
from arenaloc.io.foxglove_live import POSE_CHANNEL, FoxgloveServer, parse_host_port, pose_message  # noqa: E402

MESSAGE_DATA = 0x01  # binary opcode of a message on a subscribed channel (Foxglove WebSocket protocol)


async def _receive_pose(server: FoxgloveServer, pose: tuple[float, float, float, float]) -> tuple[dict, bytes]:
    uri = f"ws://127.0.0.1:{server.port}"
    async with websockets.connect(uri, subprotocols=["foxglove.sdk.v1"]) as ws:
        channel = None
        while channel is None:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
            if msg.get("op") == "advertise":
                channel = next(c for c in msg["channels"] if c["topic"] == POSE_CHANNEL)
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channel["id"]}]}))
        for _ in range(100):  # publish until the subscription has reached the server
            server.publish_pose(*pose)
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.1)
            except asyncio.TimeoutError:
                continue
            if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                return channel, frame
        raise AssertionError("no pose message received")


def test_loopback_client_receives_the_pose():
    pose = (12.5, 0.31, -0.72, 1.2)
    with FoxgloveServer("127.0.0.1", 0) as server:
        assert server.port > 0
        channel, frame = asyncio.run(_receive_pose(server, pose))
    assert channel["schemaName"] == "foxglove.PoseInFrame" and channel["encoding"] == "protobuf"
    subscription, log_time = struct.unpack_from("<IQ", frame, 1)
    assert subscription == 7 and log_time == 12_500_000_000
    assert frame[13:] == pose_message(*pose).encode()


def test_host_port_parsing():
    assert parse_host_port(None) == ("127.0.0.1", 8765)
    assert parse_host_port(":9000") == ("127.0.0.1", 9000)
    assert parse_host_port("0.0.0.0:9001") == ("0.0.0.0", 9001)
    with pytest.raises(ArenalocError, match="HOST:PORT"):
        parse_host_port("localhost:http")
