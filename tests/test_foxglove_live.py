"""The Foxglove WebSocket server: a loopback client subscribes to the scene's channels and receives them."""

from __future__ import annotations

import asyncio
import json
import math
import struct

import numpy as np
import pytest

pytest.importorskip("foxglove")
websockets = pytest.importorskip("websockets")

from arenaloc.errors import ArenalocError  # noqa: E402
from arenaloc.io.foxglove_live import (  # noqa: E402
    MAP_END_CROSS_M,
    POSE_CHANNEL,
    WALLS_CHANNEL,
    FoxgloveServer,
    Scene,
    beam,
    ellipse_points,
    parse_host_port,
    pose_message,
    tof_topic,
)

from .conftest import log_path, needs_data  # noqa: E402

MESSAGE_DATA = 0x01  # binary opcode of a message on a subscribed channel (Foxglove WebSocket protocol)


async def _subscribe_to_pose(ws, subscription_id: int, topic: str = POSE_CHANNEL) -> dict:  # noqa: ANN001
    """Wait for the server's advertisement of ``topic`` and subscribe to it; the channel (every
    channel advertised so far in ``channel["all"]``)."""
    advertised: dict[str, dict] = {}
    while topic not in advertised:
        msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
        if msg.get("op") == "advertise":
            advertised.update({c["topic"]: c for c in msg["channels"]})
    channel = advertised[topic]
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": subscription_id, "channelId": channel["id"]}]}))
    return {**channel, "all": advertised}


async def _receive(server: FoxgloveServer, publish, topic: str = POSE_CHANNEL) -> tuple[dict, bytes]:  # noqa: ANN001
    uri = f"ws://127.0.0.1:{server.port}"
    async with websockets.connect(uri, subprotocols=["foxglove.sdk.v1"]) as ws:
        channel = await _subscribe_to_pose(ws, 7, topic)
        for _ in range(100):  # publish until the subscription has reached the server
            publish()
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.1)
            except asyncio.TimeoutError:
                continue
            if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                return channel, frame
        raise AssertionError(f"no {topic} message received")


def test_loopback_client_receives_the_pose_on_the_wall_clock():
    """A robot's clock from its start (12.5 s) is put on the wall clock, so Foxglove does not show
    1970; the message is the pose at that stamp."""
    import time

    pose = (12.5, 0.31, -0.72, 1.2)
    with FoxgloveServer("127.0.0.1", 0) as server:
        assert server.port > 0
        channel, frame = asyncio.run(_receive(server, lambda: server.publish_pose(*pose)))
        stamp = server.stamp_s(pose[0])
    assert channel["schemaName"] == "foxglove.PoseInFrame" and channel["encoding"] == "protobuf"
    subscription, log_time = struct.unpack_from("<IQ", frame, 1)
    assert subscription == 7 and log_time == round(stamp * 1e9) and abs(stamp - time.time()) < 60
    assert frame[13:] == pose_message(stamp, *pose[1:]).encode()
    with FoxgloveServer("127.0.0.1", 0) as unix:
        assert unix.stamp_s(1.7e9) == 1.7e9  # a clock already in Unix time is kept


def test_the_scene_has_walls_beams_covariance_path_and_transform():
    """With a scene, the server advertises the walls, each rangefinder's accepted and rejected
    beams, the covariance ellipse, the path and /tf, as ``run --mcap`` names them; a client
    subscribed to the walls receives a SceneUpdate."""
    from arenaloc.arena import Arena
    from arenaloc.config import default_config

    config = default_config()
    scene = Scene.of(config, Arena.from_config(config.arena))
    cov = [1e-4, 0.0, 0.0, 0.0, 4e-4, 0.0, 0.0, 0.0, 1e-3]
    with FoxgloveServer("127.0.0.1", 0, scene) as server:
        t = iter(range(10_000))
        channel, frame = asyncio.run(_receive(
            server, lambda: server.publish_pose(float(next(t)), 0.1, -0.2, 0.3, cov, "tof2", "accepted"), WALLS_CHANNEL))
    want = {POSE_CHANNEL, WALLS_CHANNEL, "/tf", "/arenaloc/covariance", "/arenaloc/path"}
    want |= {tof_topic(s.stream, ok) for s in config.tof.sensors for ok in (True, False)}
    assert want <= set(channel["all"])
    assert channel["schemaName"] == "foxglove.SceneUpdate" and channel["all"]["/tf"]["schemaName"] == "foxglove.FrameTransforms"
    # Every wall end's coordinates are in the message (protobuf doubles, little-endian).
    assert all(struct.pack("<d", float(v)) in frame[13:] for v in np.unique(scene.walls))


def _default_scene(config=None) -> Scene:  # noqa: ANN001
    from arenaloc.arena import Arena
    from arenaloc.config import default_config

    config = config if config is not None else default_config()
    return Scene.of(config, Arena.from_config(config.arena))


def test_a_beam_ends_at_the_readings_range_and_the_map_end_is_on_the_wall():
    """The beam is as long as the reading from the sensor on the pose, along its direction; the
    map's end is where that direction meets the first wall (here 1.2 m north of the origin)."""
    walls = np.array([[-1.2, -1.2, 1.2, -1.2], [1.2, -1.2, 1.2, 1.2], [1.2, 1.2, -1.2, 1.2], [-1.2, 1.2, -1.2, -1.2]])
    x, y, yaw, angle, lever_x, lever_y = 0.1, -0.2, 0.3, math.pi / 2, 0.05, 0.02
    b = beam(walls, x, y, yaw, angle, lever_x, lever_y, 0.7)
    origin = np.array([x + math.cos(yaw) * lever_x - math.sin(yaw) * lever_y,
                       y + math.sin(yaw) * lever_x + math.cos(yaw) * lever_y])
    u = np.array([math.cos(yaw + angle), math.sin(yaw + angle)])
    np.testing.assert_allclose(b.origin, origin, atol=1e-12)
    np.testing.assert_allclose(b.end, origin + 0.7 * u, atol=1e-12)
    to_wall = np.subtract(b.map_end, origin)
    assert b.map_end[1] == pytest.approx(1.2) and u[0] * to_wall[1] - u[1] * to_wall[0] == pytest.approx(0.0, abs=1e-12)
    assert np.hypot(*np.subtract(b.map_end, b.end)) > 0.5  # the reading is short of the wall: drawn short
    # A reading without a range has no line, the map's end all the same.
    blank = beam(walls, x, y, yaw, angle, lever_x, lever_y, math.nan)
    assert blank.end is None and blank.map_end == b.map_end


def test_the_map_end_is_on_the_walls_as_the_sensor_sees_them():
    """A sensor that reads the north wall 0.28 m short has its map end there, as the filter's model does."""
    from arenaloc.config import EstimatorConfig, default_config

    data = default_config().model_dump()
    data["tof"]["sensors"][0]["wall_offsets"] = [{"wall": 2, "offset_m": 0.28}]  # tof1 (90 deg) sees north closer
    scene = _default_scene(EstimatorConfig.model_validate(data))
    name, angle, lever_x, lever_y = scene.sensors[0]
    north = float(scene.walls[:, [1, 3]].max())
    assert beam(scene.walls_of(0), 0.0, 0.0, 0.0, angle, lever_x, lever_y, 0.5).map_end[1] == pytest.approx(north - 0.28)
    assert beam(scene.walls_of(1), 0.0, 0.0, 0.0, angle, lever_x, lever_y, 0.5).map_end[1] == pytest.approx(north)


def test_a_rejected_beam_is_drawn_to_the_readings_range_on_the_rejected_topic():
    """A client subscribed to tof2's rejected beams receives the line from the sensor to the
    reading's range (its end's coordinates are in the message) and the cross at the wall, not a
    line to the wall."""
    scene = _default_scene()
    k = [name for name, *_ in scene.sensors].index("tof2")
    pose, range_m = (0.1, -0.2, 0.3), 0.5
    b = beam(scene.walls_of(k), *pose, *scene.sensors[k][1:], range_m)
    with FoxgloveServer("127.0.0.1", 0, scene) as server:
        t = iter(range(10_000))
        channel, frame = asyncio.run(_receive(
            server, lambda: server.publish_pose(float(next(t)), *pose, None, "tof2", "gated", range_m),
            tof_topic("tof2", False)))
    assert channel["schemaName"] == "foxglove.SceneUpdate"
    body = frame[13:]
    assert all(struct.pack("<d", v) in body for v in (*b.origin, *b.end))
    assert not any(struct.pack("<d", v) in body for v in b.map_end)  # no line ends at the wall
    d = MAP_END_CROSS_M * math.cos(b.direction_rad + math.pi / 4)
    assert struct.pack("<d", b.map_end[0] - d) in body and struct.pack("<d", b.map_end[0] + d) in body


def test_the_live_loop_draws_a_beam_to_the_readings_corrected_range():
    """`live --foxglove`'s sink: a tof2 reading of 5 m (beyond the 3.5 m max range: rejected),
    bias 0.02 m and scale 1.05, is drawn on the rejected topic from the sensor on the emitted pose
    to (5 - 0.02) / 1.05 m along the beam, past the wall, not to the wall."""
    from arenaloc.config import EstimatorConfig, default_config
    from arenaloc.live.loop import FoxgloveSink, LiveLocalizer, LiveOptions
    from arenaloc.live.protocol import Message, format_message

    data = default_config().model_dump()
    data["tof"]["sensors"][1].update(range_bias_m=0.02, range_scale=1.05)
    config = EstimatorConfig.model_validate(data)
    fox = FoxgloveSink("127.0.0.1", 0, config)
    try:
        loc = LiveLocalizer(config, LiveOptions(status_every_s=0, start=(0.3, -0.4, 0.2, 0.0)), [fox])
        t = iter(range(1, 100_000))

        def reading() -> None:
            loc.handle(0.0, format_message(Message("tof2", 0.01 * next(t), (5.0, 0.0, 5.0, 0.0))).encode())
            loc.flush()

        _, frame = asyncio.run(_receive(fox.server, reading, tof_topic("tof2", False)))
    finally:
        fox.close()
    scene = _default_scene(config)  # the one the sink built from the config
    pose = loc.latest  # no IMU, no accepted reading: the pose stays where it started
    assert loc.latest.verdict != "accepted" and pose.state[0] == 0.3 and pose.state[3] == -0.4
    b = beam(scene.walls_of(1), pose.state[0], pose.state[3], pose.state[6], *scene.sensors[1][1:],
             (5.0 - 0.02) / 1.05)
    assert all(struct.pack("<d", v) in frame[13:] for v in (*b.origin, *b.end))
    assert b.end[0] < scene.walls[:, 0].min()  # past the west wall, where the old beam stopped


def test_ellipse_points_lie_at_two_sigma():
    cov = np.array([[4e-4, 1e-4], [1e-4, 1e-4]])
    pts = ellipse_points(1.0, -1.0, cov)
    d = pts - np.array([1.0, -1.0])
    mahalanobis = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d)
    np.testing.assert_allclose(mahalanobis, 4.0, rtol=1e-9)


def test_the_live_layout_names_the_live_topics():
    from importlib import resources

    layout = json.loads(resources.files("arenaloc").joinpath("foxglove_live_layout.json").read_text())
    topics = layout["configById"]["3D!arenaloc"]["topics"]
    assert {POSE_CHANNEL, WALLS_CHANNEL, "/arenaloc/covariance", "/arenaloc/path", tof_topic("tof1", True)} <= set(topics)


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
    # Stamped on the wall clock (the log's clock starts at zero): the message is one emitted pose
    # at that stamp.
    stamp = log_time / 1e9
    assert frame[13:] in {pose_message(stamp, r["x_m"], r["y_m"], r["yaw_rad"]).encode() for r in poses}, \
        "the pose sent to Foxglove is not one `live` emitted"
