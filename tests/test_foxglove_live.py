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

from .conftest import log_path, needs_data  # noqa: E402

MESSAGE_DATA = 0x01  # binary opcode of a message on a subscribed channel (Foxglove WebSocket protocol)


async def _subscribe_to_pose(ws, subscription_id: int) -> dict:  # noqa: ANN001 - websocket
    """Wait for the server's advertisement of the pose channel and subscribe to it; the channel."""
    channel = None
    while channel is None:
        msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
        if msg.get("op") == "advertise":
            channel = next(c for c in msg["channels"] if c["topic"] == POSE_CHANNEL)
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": subscription_id, "channelId": channel["id"]}]}))
    return channel


async def _receive_pose(server: FoxgloveServer, pose: tuple[float, float, float, float]) -> tuple[dict, bytes]:
    uri = f"ws://127.0.0.1:{server.port}"
    async with websockets.connect(uri, subprotocols=["foxglove.sdk.v1"]) as ws:
        channel = await _subscribe_to_pose(ws, 7)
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


async def _first_live_pose(port: int, deadline_s: float = 60.0) -> bytes:
    """Connect (retrying until `live` listens), subscribe to the pose channel, return the first message frame."""
    uri = f"ws://127.0.0.1:{port}"
    loop = asyncio.get_running_loop()
    end = loop.time() + deadline_s
    while True:
        try:
            ws = await websockets.connect(uri, subprotocols=["foxglove.sdk.v1"])
            break
        except OSError:
            if loop.time() > end:
                raise
            await asyncio.sleep(0.2)
    async with ws:
        await _subscribe_to_pose(ws, 3)
        while True:
            frame = await asyncio.wait_for(ws.recv(), 10)
            if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                return frame


@needs_data
def test_live_replay_serves_its_poses_to_a_loopback_foxglove_client(tmp_path):
    """`arenaloc live --source replay:... --foxglove 127.0.0.1:PORT`: a client on loopback receives
    the pose channel, and each message is the pose `live` emitted at that time."""
    import os
    import signal
    import socket
    import subprocess
    import sys
    from pathlib import Path

    log = log_path("task1_1")
    with socket.socket() as s:  # a free port (released just before `live` binds it)
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    src = str(Path(__file__).resolve().parents[1] / "src")
    env = {**os.environ, "PYTHONPATH": src + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = tmp_path / "out.jsonl"
    with out.open("w") as out_file:
        proc = subprocess.Popen([sys.executable, "-m", "arenaloc", "live", "--source", f"replay:{log}?speed=1",
                                 "--foxglove", f"127.0.0.1:{port}", "--status", "0"], env=env, stdout=out_file,
                                stderr=subprocess.PIPE, text=True)
        try:
            frame = asyncio.run(_first_live_pose(port))
        finally:
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    _, log_time = struct.unpack_from("<IQ", frame, 1)
    poses = [r for r in map(json.loads, out.read_text().splitlines()) if r["type"] == "pose"]
    same_time = [r for r in poses if round(r["t_s"] * 1e9) == log_time]
    assert same_time, "the pose sent to Foxglove is not one `live` emitted"
    assert frame[13:] in {pose_message(r["t_s"], r["x_m"], r["y_m"], r["yaw_rad"]).encode() for r in same_time}
