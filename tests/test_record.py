"""Session recording and replay with real processes: `hydroarm serve` (built-in simulator),
`hydroarm record` and `hydroarm replay`, read back with the `mcap` library."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import jsonschema
import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader

from conftest import TOKEN, free_port
from hydroarm import bus, load_robot
from hydroarm.record import Replayer, read_recording, start_recorder_process

EXE = str(Path(sys.executable).with_name("hydroarm"))
ROBOT = "hrm7"


def key(name: str) -> str:
    return bus.key(ROBOT, name)


def spawn(log: Path, *args: str) -> subprocess.Popen:
    out = open(log, "w")  # noqa: SIM115 (the child keeps it)
    return subprocess.Popen([EXE, *args], stdout=out, stderr=subprocess.STDOUT,
                            env={**os.environ, "PYTHONUNBUFFERED": "1",
                                 "HYDROARM_TOKEN": TOKEN})


def wait_for(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def stop(proc: subprocess.Popen, sig=signal.SIGINT) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


class Witness:
    """A test session that sees what the recorder should see, to compare with the file."""

    def __init__(self, connect: list[str]):
        self.session = zenoh.open(bus.session_config(listen=[], connect=connect))
        self.lock = threading.Lock()
        self.samples: list[tuple[str, dict]] = []
        self.frozen = False

        def on_sample(s):
            msg = json.loads(s.payload.to_bytes())
            with self.lock:
                if not self.frozen:
                    self.samples.append((str(s.key_expr), msg))

        self.sub = self.session.declare_subscriber(key("**"), on_sample)

    def on(self, name: str) -> list[dict]:
        with self.lock:
            return [m for k, m in self.samples if k == key(name)]

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def start_recorder(tmp: Path, endpoint: str, out: Path) -> subprocess.Popen:
    log = tmp / f"{out.stem}.log"
    proc = spawn(log, "record", "--robot", ROBOT, "--out", str(out),
                 "--zenoh-connect", endpoint)
    wait_for(lambda: "Ctrl-C to stop" in log.read_text() or proc.poll() is not None, 20,
             "the recorder")
    assert proc.poll() is None, log.read_text()
    time.sleep(0.3)  # its subscription reaches the publishers
    return proc


def estop_message(source: str, active: bool = True) -> bytes:
    return json.dumps({"schema": 1, "robot": ROBOT, "stamp_ns": time.time_ns(),
                       "active": active, "reason": "test", "source": source}).encode()


@pytest.fixture(scope="module")
def session_recording(tmp_path_factory):
    """A scripted session: the resting stream, a REST target where it is accepted, an e-stop
    raised on the Zenoh key, a rate command; recorded by `hydroarm record`, witnessed by a
    test subscriber."""
    tmp = tmp_path_factory.mktemp("rec")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    http = free_port()
    serve = spawn(tmp / "serve.log", "serve", "--robot", ROBOT, "--no-console",
                  "--port", str(http), "--viser-port", str(free_port()), "--rate", "100",
                  "--zenoh-listen", endpoint)
    witness = rec = None
    out = tmp / "session.mcap"
    try:
        witness = Witness([endpoint])
        wait_for(lambda: witness.on("state") and witness.on("setpoint/joints"), 20,
                 "serve's stream and its simulator\n" + (tmp / "serve.log").read_text())
        rec = start_recorder(tmp, endpoint, out)
        with witness.lock:
            witness.samples.clear()  # from here on the recorder must have all of it
        time.sleep(0.5)  # at rest
        auth = {"Authorization": f"Bearer {TOKEN}"}
        base = f"http://127.0.0.1:{http}"
        lease = httpx.post(f"{base}/api/control", headers=auth, json={"holder": "recording"},
                           timeout=5).json()["lease"]
        q = np.array(httpx.get(f"{base}/api/robot", headers=auth, timeout=5).json()["home"])
        q[0] += 0.15
        r = httpx.post(f"{base}/api/target", json={"joints": q.tolist()}, timeout=5,
                       headers={**auth, "X-Hydroarm-Lease": lease})
        moved = r.status_code == 200
        assert moved, r.text
        if moved:
            aimed = r.json()["joints"]

            def arrived() -> bool:
                last = witness.on("setpoint/joints")[-1]
                return (abs(last["position"][0] - aimed[0]) < 1e-6
                        and max(map(abs, last["velocity"])) < 1e-9)

            wait_for(arrived, 15, "the move to finish")
        time.sleep(0.3)
        witness.session.put(key("command/twist"), json.dumps(
            {"linear": [0, 0, 0], "angular": [0, 0, 0], "source": "test"}))
        witness.session.put(key("estop"), estop_message("test"))
        wait_for(lambda: witness.on("setpoint/joints")[-1]["mode"] == "estop", 5, "e-stop")
        time.sleep(1.3)  # a latched e-stop is repeated once a second
        with witness.lock:
            witness.frozen = True  # what it saw while the recorder surely listened
        assert stop(rec) == 0, (tmp / "session.log").read_text()
        yield {"file": out, "witness": witness, "moved": moved, "tmp": tmp,
               "recorder_log": (tmp / "session.log").read_text()}
    finally:
        for p in (rec, serve):
            if p is not None:
                stop(p)
        if witness is not None:
            witness.close()


def _covered(recorded: list[dict], witnessed: list[dict], field: str = "seq") -> None:
    """Where the recorder and the witness both listened, the file has exactly what the witness
    saw (so a gap in ``seq`` is a tick the stream skipped, not a message the recorder lost)."""
    got = [m[field] for m in recorded]
    seen = [m[field] for m in witnessed]
    assert got == sorted(got) and len(set(got)) == len(got)
    lo, hi = max(got[0], seen[0]), min(got[-1], seen[-1])
    assert [g for g in got if lo <= g <= hi] == [w for w in seen if lo <= w <= hi]
    # and both listened most of the time (the witness starts later, and goes on a little
    # after the recorder stopped): the overlap is most of what the witness saw
    assert len([w for w in seen if lo <= w <= hi]) >= 0.8 * len(seen)


def test_the_recording_has_every_setpoint_state_and_estop_with_schemas(session_recording):
    path, witness = session_recording["file"], session_recording["witness"]
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()  # a cleanly closed file has its summary
        assert summary is not None and summary.statistics.message_count > 0
        by_topic = {c.topic: c for c in summary.channels.values()}
        for name, schema_name in (("setpoint/joints", "setpoint"),
                                  ("setpoint/actuators", "setpoint"),
                                  ("state", "state"), ("estop", "estop")):
            ch = by_topic[key(name)]
            assert ch.message_encoding == "json"
            schema = summary.schemas[ch.schema_id]
            assert schema.encoding == "jsonschema" and schema.name == f"hydroarm.{schema_name}"
            assert json.loads(schema.data) == bus.schema(schema_name)
        assert key("command/twist") in by_topic
        attachments = {a.name: a for a in reader.iter_attachments()}
        model = load_robot(ROBOT).model.path
        assert attachments[model.name].data == Path(model).read_bytes()
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["hydroarm"]["robot"] == ROBOT
        decoded = {}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            decoded.setdefault(channel.topic, []).append(json.loads(message.data))

    for name, schema_name in (("setpoint/joints", "setpoint"), ("state", "state"),
                              ("estop", "estop")):
        validator = jsonschema.Draft202012Validator(bus.schema(schema_name))
        for msg in decoded[key(name)]:
            validator.validate(msg)
    _covered(decoded[key("setpoint/joints")], witness.on("setpoint/joints"))
    _covered(decoded[key("setpoint/actuators")], witness.on("setpoint/actuators"))
    _covered(decoded[key("state")], witness.on("state"))
    assert decoded[key("estop")] == witness.on("estop")  # every one, in order
    assert {m["source"] for m in decoded[key("estop")]} >= {"test"}
    assert len(decoded[key("estop")]) >= 3  # the test's, the dashboard's, a repeat
    assert decoded[key("command/twist")] == witness.on("command/twist")
    modes = {m["mode"] for m in decoded[key("setpoint/joints")]}
    assert "estop" in modes
    if session_recording["moved"]:
        q0 = [m["position"][0] for m in decoded[key("setpoint/joints")]]
        assert max(q0) - min(q0) > 0.1
    alive = {(m["key"], m["alive"]) for m in decoded[key("alive/controller")]}
    assert (key("alive/controller"), True) in alive


def test_replay_into_the_simulator_reproduces_the_commanded_joints(session_recording):
    rec = read_recording(session_recording["file"])
    recorded = {m["seq"]: m for m in rec.on(key("setpoint/joints"))}
    with Replayer(session_recording["file"], speed=1.0) as replayer:
        assert replayer.private and replayer.endpoint.startswith("tcp/127.0.0.1:")
        heard = Witness([replayer.endpoint])
        try:
            joints_pub = replayer._pubs[key("setpoint/joints")]
            wait_for(lambda: joints_pub.matching_status.matching, 5, "the witness subscribed")
            time.sleep(0.2)
            t0 = time.monotonic()
            sent = replayer.play()
            took = time.monotonic() - t0
            time.sleep(0.3)
            got = heard.on("setpoint/joints")
            states = list(replayer.states)
        finally:
            heard.close()
    span = (max(m["stamp_ns"] for m in recorded.values())
            - min(m["stamp_ns"] for m in recorded.values())) / 1e9
    assert sent == len(replayer.items)
    assert span * 0.95 < took < span + 1.0  # at its own pace
    assert sorted(m["seq"] for m in got) == sorted(recorded)
    worst = max(np.abs(np.subtract(m["position"], recorded[m["seq"]]["position"])).max()
                for m in got)
    assert worst < 1e-9
    # The simulator followed the replayed stream: it reports recorded seqs and ends where the
    # recording's last setpoint was (within its servo and leakage error: at the recorded pace
    # it keeps up, as the recorded simulator did).
    followed = {s["setpoint_seq"] for s in states if s["setpoint_seq"] is not None}
    assert followed and followed <= set(recorded)
    last = recorded[max(recorded)]["position"]
    assert np.abs(np.subtract(states[-1]["joints"]["position"], last)).max() < 2e-3


def test_replay_command_runs_privately_and_refuses_the_network(session_recording):
    res = subprocess.run([EXE, "replay", str(session_recording["file"]), "--speed", "10"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "into a private simulator on tcp/127.0.0.1:" in res.stdout
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    n = len(read_recording(session_recording["file"]).on(key("setpoint/joints")))
    # ten times too fast for the simulator's speed limits: it ran, and said how far behind
    assert summary["setpoints"] == n and summary["sent"] >= n and "sim_final_error_rad" in summary
    res = subprocess.run([EXE, "replay", str(session_recording["file"]), "--to-network",
                          "--zenoh-connect", "tcp/127.0.0.1:9"], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 2 and "refused" in res.stderr and "lease" in res.stderr


def test_a_killed_recorder_leaves_a_readable_file(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    serve = spawn(tmp_path / "serve.log", "serve", "--robot", ROBOT, "--no-console",
                  "--port", str(free_port()), "--viser-port", str(free_port()),
                  "--zenoh-listen", endpoint)
    witness = rec = None
    out = tmp_path / "killed.mcap"
    try:
        witness = Witness([endpoint])
        wait_for(lambda: witness.on("state"), 20, "serve")
        rec = start_recorder(tmp_path, endpoint, out)
        with witness.lock:
            witness.samples.clear()  # from here on the recorder must have all of it
        time.sleep(2.0)
        rec.kill()  # SIGKILL: no chance to write the summary
        rec.wait()
        killed_at = time.time_ns()
        seen = witness.on("setpoint/joints")
    finally:
        for p in (rec, serve):
            if p is not None:
                stop(p)
        if witness is not None:
            witness.close()
    with open(out, "rb") as f, pytest.raises(Exception):  # noqa: B017 (mcap: no footer)
        make_reader(f).get_summary()
    recording = read_recording(out)
    assert not recording.complete
    got = recording.on(key("setpoint/joints"))
    assert len(got) > 100  # flushed at least every 0.25 s
    _covered(got, seen)
    # at most about a flush interval (0.25 s) lost before the kill
    assert killed_at - got[-1]["stamp_ns"] < 0.6e9
    assert {s.name for s in recording.schemas.values()} >= {"hydroarm.setpoint",
                                                             "hydroarm.state"}
    assert recording.robot == ROBOT and recording.attachments


def test_a_1khz_stream_is_recorded_without_losing_a_message(tmp_path):
    arm = load_robot(ROBOT)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(bus.session_config(listen=[endpoint]))
    out = tmp_path / "fast.mcap"
    rec = None
    n = 3000
    try:
        pub = bus.publisher(session, key("setpoint/joints"))
        rec = start_recorder(tmp_path, endpoint, out)
        wait_for(lambda: pub.matching_status.matching, 10, "the recorder subscribed")
        q = arm.home
        t0 = time.perf_counter()
        for seq in range(n):
            while time.perf_counter() < t0 + seq * 1e-3:
                pass
            pub.put(bus.encode_setpoint(robot=ROBOT, seq=seq, stamp_ns=time.time_ns(),
                                        kind="joints", mode="track", names=arm.joint_names,
                                        position=q + 1e-6 * seq, velocity=q * 0,
                                        units=["rad"] * arm.dof))
        rate = n / (time.perf_counter() - t0)
        time.sleep(0.5)
        assert stop(rec) == 0
    finally:
        if rec is not None:
            stop(rec)
        session.close()
    seqs = [m["seq"] for m in read_recording(out).on(key("setpoint/joints"))]
    assert rate > 900, f"the test publisher managed only {rate:.0f} Hz"
    assert seqs == list(range(n))


def test_start_recorder_process_records_and_finishes(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(bus.session_config(listen=[endpoint]))
    out = tmp_path / "child.mcap"
    handle = start_recorder_process(ROBOT, bus.session_config(listen=["tcp/127.0.0.1:0"]),
                                    out, connect=[endpoint])
    try:
        assert handle.wait_ready(20)
        pub = bus.publisher(session, key("estop"))
        wait_for(lambda: pub.matching_status.matching, 10, "the child recorder subscribed")
        for _ in range(5):
            pub.put(estop_message("child-test"))
        time.sleep(0.5)
    finally:
        code = handle.stop()
        session.close()
    assert code == 0
    recording = read_recording(out)
    assert recording.complete
    assert [m["source"] for m in recording.on(key("estop"))] == ["child-test"] * 5


def test_serve_records_and_a_replay_flies_through_the_dashboard_with_the_lease(tmp_path):
    """`serve --record`: the session is in the file; `replay --to-dashboard`: the recording is
    flown through a dashboard's own authority (lease, limits), never around it."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    http = free_port()
    out = tmp_path / "served.mcap"
    serve = spawn(tmp_path / "serve.log", "serve", "--robot", ROBOT, "--no-console",
                  "--port", str(http), "--zenoh-listen", endpoint, "--record", str(out))
    base = f"http://127.0.0.1:{http}"
    auth = {"Authorization": f"Bearer {TOKEN}"}
    try:
        wait_for(lambda: "recording to" in (tmp_path / "serve.log").read_text() and
                 _healthy(base), 30, "serve with its recorder")
        lease = httpx.post(f"{base}/api/control", headers=auth, json={}).json()["lease"]
        q = np.array(httpx.get(f"{base}/api/robot", headers=auth).json()["home"])
        q[0] += 0.2
        r = httpx.post(f"{base}/api/target", json={"joints": q.tolist()},
                       headers={**auth, "X-Hydroarm-Lease": lease})
        assert r.status_code == 200, r.text
        time.sleep(2.0)
        httpx.delete(f"{base}/api/control", headers={**auth, "X-Hydroarm-Lease": lease})
    finally:
        assert stop(serve) == 0, (tmp_path / "serve.log").read_text()
    recording = read_recording(out)
    assert recording.complete
    joints = recording.on(key("setpoint/joints"))
    assert len(joints) > 150 and max(m["position"][0] for m in joints) > 0.15
    assert recording.on(key("events"))  # the audit trail is in it too
    # replay it into a fresh dashboard: through its lease, its limits, its stream
    http2 = free_port()
    serve2 = spawn(tmp_path / "serve2.log", "serve", "--robot", ROBOT, "--no-console",
                   "--port", str(http2), "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}")
    base2 = f"http://127.0.0.1:{http2}"
    try:
        wait_for(lambda: _healthy(base2), 30, "the second dashboard")
        res = subprocess.run([EXE, "replay", str(out), "--to-dashboard", base2, "--speed", "2"],
                             capture_output=True, text=True, timeout=120,
                             env={**os.environ, "HYDROARM_TOKEN": TOKEN})
        assert res.returncode == 0, res.stdout + res.stderr
        summary = json.loads(res.stdout.strip().splitlines()[-1])
        assert summary["targets_sent"] > 10 and summary["refused"] is None
        events = httpx.get(f"{base2}/api/events", headers=auth,
                           params={"kind": "lease"}).json()["events"]
        assert any("replay served.mcap" in e["message"] for e in events)
        wait_for(lambda: abs(httpx.get(f"{base2}/api/state", headers=auth).json()["setpoint"][
            "joints"]["position"][0] - joints[-1]["position"][0]) < 1e-3, 20,
            "the arm at the recording's end")
        # without the token it refuses, before sending anything
        res = subprocess.run([EXE, "replay", str(out), "--to-dashboard", base2],
                             capture_output=True, text=True, timeout=60,
                             env={k: v for k, v in os.environ.items()
                                  if k != "HYDROARM_TOKEN"})
        assert res.returncode == 2 and "token" in res.stderr
    finally:
        stop(serve2)


def _healthy(base: str) -> bool:
    try:
        return httpx.get(f"{base}/healthz", timeout=1).json()["controller_online"] is True
    except (httpx.HTTPError, ValueError):
        return False
