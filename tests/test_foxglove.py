"""The Foxglove live view, through a minimal client of the Foxglove WebSocket protocol: JSON
text messages with an ``op`` (serverInfo, advertise, subscribe), binary message data (opcode 1,
subscription id u32, log time u64, payload)."""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from websockets.sync.client import connect

from conftest import free_port
from hydroarm import bus, load_robot
from hydroarm.foxglove import frame_chain, frame_transforms, start_foxglove_process
from hydroarm.kinematics.rotations import quat_to_matrix

EXE = str(Path(sys.executable).with_name("hydroarm"))
ROBOT = "hrm7"
# The SDK's server speaks foxglove.sdk.v1 (the v1 message set under the SDK's name); the
# protocol spec's name is offered too, as Foxglove's own client does.
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


def open_client(port: int, timeout: float = 15.0):
    deadline = time.monotonic() + timeout
    while True:
        try:
            return connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS,
                           compression=None, open_timeout=5)
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def advertised(ws, want: set[str], timeout: float = 5.0) -> tuple[dict, dict[str, dict]]:
    """serverInfo, then channels from advertise messages until every topic in ``want``."""
    info, channels = None, {}
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not (info and want <= set(channels)):
        msg = ws.recv(timeout=deadline - time.monotonic())
        if isinstance(msg, str):
            d = json.loads(msg)
            if d["op"] == "serverInfo":
                info = d
            elif d["op"] == "advertise":
                channels.update({c["topic"]: c for c in d["channels"]})
    return info, channels


def test_the_frame_chain_composes_to_the_forward_kinematics():
    arm = load_robot(ROBOT)
    q = arm.home + 0.1
    chain = frame_chain(arm, q)
    T = np.eye(4)
    parent = "base"
    for frame_parent, child, p, quat in chain:
        assert frame_parent == parent
        step = np.eye(4)
        step[:3, :3] = quat_to_matrix(quat)
        step[:3, 3] = p
        T = T @ step
        parent = child
    assert parent == "tool" and len(chain) == arm.dof + 2
    assert np.abs(T - arm.fk(q)).max() < 1e-12
    assert frame_transforms(arm, q, 1_700_000_000_123_456_789) is not None


def test_foxglove_command_advertises_the_channels_and_streams(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs = []
    try:
        with open(tmp_path / "serve.log", "w") as out:
            procs.append(subprocess.Popen(
                [EXE, "serve", "--robot", ROBOT, "--no-console", "--port", str(free_port()),
                 "--viser-port", str(free_port()), "--zenoh-listen", endpoint],
                stdout=out, stderr=subprocess.STDOUT, env=env))
        with open(tmp_path / "foxglove.log", "w") as out:
            procs.append(subprocess.Popen(
                [EXE, "foxglove", "--robot", ROBOT, "--port", str(port),
                 "--zenoh-connect", endpoint], stdout=out, stderr=subprocess.STDOUT, env=env))
        ws = open_client(port)
        try:
            assert ws.subprotocol in SUBPROTOCOLS
            want = {bus.key(ROBOT, k) for k in ("setpoint/joints", "setpoint/actuators",
                                                "state", "estop", "alive")} | {"/tf"}
            info, channels = advertised(ws, want)
            assert info is not None and info["name"] == f"hydroarm {ROBOT}"
            assert want <= set(channels), sorted(channels)
            sp = channels[bus.key(ROBOT, "setpoint/joints")]
            assert sp["encoding"] == "json" and sp["schemaEncoding"] == "jsonschema"
            assert json.loads(sp["schema"]) == bus.schema("setpoint")
            assert channels["/tf"]["schemaName"] == "foxglove.FrameTransforms"
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 1, "channelId": sp["id"]},
                {"id": 2, "channelId": channels["/tf"]["id"]}]}))
            got: dict[int, list[bytes]] = {1: [], 2: []}
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline and not (len(got[1]) > 5 and got[2]):
                msg = ws.recv(timeout=deadline - time.monotonic())
                if isinstance(msg, bytes) and msg[0] == 1:
                    sub_id, log_time = struct.unpack_from("<IQ", msg, 1)
                    assert abs(log_time - time.time_ns()) < 5e9
                    got[sub_id].append(msg[13:])
        finally:
            ws.close()
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    setpoints = [json.loads(b) for b in got[1]]
    assert len(setpoints) > 5 and got[2], (tmp_path / "foxglove.log").read_text()
    seqs = [m["seq"] for m in setpoints]
    assert seqs == sorted(seqs) and setpoints[-1]["robot"] == ROBOT
    assert len(setpoints[-1]["position"]) == load_robot(ROBOT).dof


def test_start_foxglove_process_serves(tmp_path):
    import zenoh

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    peer = zenoh.open(bus.session_config(listen=[endpoint]))
    handle = start_foxglove_process(ROBOT, bus.session_config(listen=["tcp/127.0.0.1:0"]),
                                    port=port, connect=[endpoint])
    try:
        assert handle.wait_ready(30)
        ws = open_client(port)
        try:
            _, channels = advertised(ws, {"/tf", bus.key(ROBOT, "state")})
            assert {"/tf", bus.key(ROBOT, "state")} <= set(channels)
        finally:
            ws.close()
    finally:
        code = handle.stop()
        peer.close()
    assert code == 0


if __name__ == "__main__":
    raise SystemExit(pytest.main([__file__]))
