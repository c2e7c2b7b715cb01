"""Session recording to MCAP, and replay into a private simulator.

``SessionRecorder`` is a Zenoh participant of its own: it subscribes to everything under
``hydroarm/<robot>/**`` and to the liveliness tokens under ``alive/``, and writes one MCAP
channel per key (JSON messages, each with its shipped JSON Schema in the ``jsonschema``
encoding, which Foxglove reads). The robot model (TOML) and, where ``hydroarm.urdf`` exists,
the URDF are attachments. The file is chunked and flushed at least every ``flush_interval_s``,
so a recorder killed outright leaves a readable file (``read_recording`` rebuilds what the
missing summary would have said); on ``stop()`` it is finished with a summary and indexes.

``Replayer`` plays a recording's setpoints and e-stops back, at their own pace or faster, into
a simulated controller it starts on a private loopback endpoint: nothing else can hear it.
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import zenoh
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from . import bus
from .children import Child, dialing_config
from .robot import Robot

log = logging.getLogger("hydroarm.record")

PROFILE = ""  # no well-known MCAP profile: plain JSON messages with JSON Schemas
LIVELINESS_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "hydroarm liveliness token (recorded)",
    "description": "A Zenoh liveliness token under hydroarm/<robot>/alive/ appeared (alive "
                   "true) or went away (alive false), as the recorder saw it.",
    "type": "object",
    "required": ["key", "alive", "stamp_ns"],
    "properties": {"key": {"type": "string"}, "alive": {"type": "boolean"},
                   "stamp_ns": {"type": "integer"}},
}


def shipped_schemas() -> dict[str, bytes]:
    """Every ``hydroarm/schemas/<name>.schema.json``, by name."""
    folder = resources.files("hydroarm").joinpath("schemas")
    return {p.name.removesuffix(".schema.json"): p.read_bytes() for p in folder.iterdir()
            if p.name.endswith(".schema.json")}


def schema_name_for(suffix: str, available: set[str]) -> str | None:
    """The shipped schema of a key below ``hydroarm/<robot>/``: ``setpoint/joints`` ->
    ``setpoint``, ``command/twist`` -> ``command_twist`` or ``twist`` or ``command``."""
    parts = suffix.split("/")
    for name in ("_".join(parts), parts[-1], parts[0]):
        if name in available:
            return name
    return None


@dataclass
class _Counts:
    messages: Counter = field(default_factory=Counter)
    dropped: int = 0


class SessionRecorder:
    """Record one robot's Zenoh traffic into an MCAP file (see the module docstring)."""

    def __init__(self, arm: Robot | str, config: zenoh.Config, path: str | Path, *,
                 chunk_size: int = 256 * 1024, flush_interval_s: float = 0.25):
        from . import load_robot

        self.arm = arm if isinstance(arm, Robot) else load_robot(arm)
        self.path = Path(path)
        self._config = config
        self._chunk_size = chunk_size
        self._flush_interval_s = flush_interval_s
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._counts = _Counts()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._session: zenoh.Session | None = None
        self._subs: list = []
        self._prefix = bus.key(self.arm.id, "")

    # -- lifecycle -----------------------------------------------------------------------------
    def start(self) -> SessionRecorder:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")  # noqa: SIM115 (closed in stop)
        self._writer = Writer(self._file, chunk_size=self._chunk_size,
                              compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library="hydroarm record")
        self._write_model()
        self._schemas = shipped_schemas()
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: Counter = Counter()
        self._writer.flush()
        self._thread = threading.Thread(target=self._run, name="hydroarm-recorder", daemon=True)
        self._thread.start()
        self._session = s = bus.open_session(self._config)
        robot = self.arm.id
        self._subs = [
            s.declare_subscriber(bus.key(robot, "**"), self._on_sample),
            s.liveliness().declare_subscriber(bus.key(robot, "alive/**"), self._on_alive,
                                              history=True),
        ]
        log.info("recording %s to %s", bus.key(robot, "**"), self.path)
        return self

    def stop(self) -> dict[str, int]:
        """Stop listening, write what is queued, finish the file (summary, indexes)."""
        if self._session is not None:
            for sub in self._subs:
                sub.undeclare()
            self._session.close()
            self._session = None
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
            self._thread = None
        self._writer.finish()
        self._file.close()
        log.info("recording finished: %s, %d messages", self.path, self.total)
        return dict(self._counts.messages)

    def __enter__(self) -> SessionRecorder:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic so far."""
        return dict(self._counts.messages)

    @property
    def total(self) -> int:
        return sum(self._counts.messages.values())

    # -- Zenoh callbacks: only queue (the writer thread does the I/O) ---------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._queue.put(("data", str(sample.key_expr), time.time_ns(),
                         sample.payload.to_bytes()))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        key = str(sample.key_expr)
        alive = sample.kind == zenoh.SampleKind.PUT
        self._queue.put(("alive", key, now, json.dumps(
            {"key": key, "alive": alive, "stamp_ns": now}, separators=(",", ":")).encode()))

    # -- the writer thread --------------------------------------------------------------------
    def _run(self) -> None:
        last_flush = time.monotonic()
        while True:
            try:
                item = self._queue.get(timeout=0.05)
            except queue.Empty:
                item = None
                if self._stop.is_set():
                    break
            if item is not None:
                self._write(*item)
            if time.monotonic() - last_flush >= self._flush_interval_s:
                self._writer.flush()  # finishes the chunk: a kill loses at most this much
                self._file.flush()
                last_flush = time.monotonic()

    def _write(self, kind: str, key: str, log_ns: int, payload: bytes) -> None:
        channel_id = self._channels.get(key)
        if channel_id is None:
            channel_id = self._register(kind, key)
        publish_ns = log_ns
        if kind == "data":
            try:
                stamp = json.loads(payload).get("stamp_ns")
            except (ValueError, AttributeError):
                stamp = None
            if isinstance(stamp, int) and 0 <= stamp < 2**64:
                publish_ns = stamp
        seq = self._sequence[key]
        self._sequence[key] = (seq + 1) % 2**32
        self._writer.add_message(channel_id=channel_id, log_time=log_ns, data=payload,
                                 publish_time=publish_ns, sequence=seq)
        self._counts.messages[key] += 1

    def _register(self, kind: str, key: str) -> int:
        if kind == "alive":
            name, data = "hydroarm.liveliness", json.dumps(LIVELINESS_SCHEMA).encode()
        else:
            suffix = key.removeprefix(self._prefix)
            shipped = schema_name_for(suffix, set(self._schemas))
            name = f"hydroarm.{shipped}" if shipped else ""
            data = self._schemas[shipped] if shipped else b""
        schema_id = 0  # a channel without a schema
        if name:
            schema_id = self._schema_ids.get(name) or self._writer.register_schema(
                name=name, encoding="jsonschema", data=data)
            self._schema_ids[name] = schema_id
        channel_id = self._writer.register_channel(
            topic=key, message_encoding="json", schema_id=schema_id,
            metadata={"zenoh": "liveliness" if kind == "alive" else "put"})
        self._channels[key] = channel_id
        return channel_id

    def _write_model(self) -> None:
        now = time.time_ns()
        arm = self.arm
        model_path = Path(arm.model.path)
        self._writer.add_attachment(create_time=now, log_time=now, name=model_path.name,
                                    media_type="application/toml", data=model_path.read_bytes())
        meta = {"robot": arm.id, "model_file": model_path.name, "dof": str(arm.dof),
                "joint_names": json.dumps(list(arm.joint_names)),
                "actuator_names": json.dumps(list(arm.actuator_names)),
                "started_ns": str(now), "keys": bus.key(arm.id, "**")}
        try:
            from .urdf import urdf_xml  # written by another change; optional here
        except ImportError:
            urdf_xml = None
        if urdf_xml is not None:
            try:
                xml = urdf_xml(arm)
            except Exception as exc:  # a URDF problem must not stop the recording
                log.warning("no URDF attached: %s", exc)
            else:
                self._writer.add_attachment(create_time=now, log_time=now,
                                            name=f"{arm.id}.urdf", media_type="application/xml",
                                            data=xml.encode())
                meta["urdf"] = f"{arm.id}.urdf"
        self._writer.add_metadata("hydroarm", meta)


# -- the recorder in a process of its own (for `serve --record`) -------------------------------
def _recorder(robot: str, config_json: str, path: str) -> SessionRecorder:
    return SessionRecorder(robot, zenoh.Config.from_json5(config_json), path).start()


def start_recorder_process(robot: str, config: zenoh.Config | str, path: str | Path, *,
                           connect: list[str] | None = None) -> Child:
    """Run a ``SessionRecorder`` in its own process (``hydroarm.children.Child``: spawned,
    ended by ``stop()`` or by its parent going away; the file is finished either way).

    ``config`` is the Zenoh config to record with (a ``zenoh.Config`` or its JSON5 text). Its
    listen endpoints are dropped (a recorder only dials); ``connect`` replaces its connect
    endpoints, e.g. with the dashboard's own listen endpoint.
    """
    return Child("hydroarm-recorder", _recorder, robot, dialing_config(config, connect),
                 str(path))


# -- reading ----------------------------------------------------------------------------------
@dataclass
class Recording:
    """What a recording holds: messages in file order, plus schemas, channels, attachments."""

    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    messages: list[tuple[Channel, Message]]
    attachments: list[Attachment]
    metadata: list[Metadata]
    complete: bool  # False: no summary (the recorder was killed); rebuilt from the records

    def on(self, topic: str) -> list[dict]:
        """The decoded JSON messages of one topic, in file order."""
        return [json.loads(m.data) for c, m in self.messages if c.topic == topic]

    @property
    def robot(self) -> str | None:
        for m in self.metadata:
            if m.name == "hydroarm":
                return m.metadata.get("robot")
        return None


def read_recording(path: str | Path) -> Recording:
    """Read a recording; one whose writer was killed is read up to its last whole record."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[tuple[Channel, Message]] = []
    attachments: list[Attachment] = []
    metadata: list[Metadata] = []
    with open(path, "rb") as f:
        try:
            summary = make_reader(f).get_summary()
        except (McapError, EOFError, ValueError, OSError):
            summary = None
        f.seek(0)
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    messages.append((channels[record.channel_id], record))
                elif isinstance(record, Attachment):
                    attachments.append(record)
                elif isinstance(record, Metadata):
                    metadata.append(record)
        except (McapError, EOFError, ValueError) as exc:  # a truncated tail
            if summary is not None:
                raise
            log.info("%s ends mid-record (%s): read up to there", path, exc)
    return Recording(schemas, channels, messages, attachments, metadata,
                     complete=summary is not None)


# -- replay -----------------------------------------------------------------------------------
def _free_loopback_endpoint() -> str:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


class Replayer:
    """Play a recording's setpoints (and e-stops) back, by default into a private simulator.

    ``start()`` opens a session on a private loopback endpoint (multicast off, nothing dialled)
    and a ``SimulatedController`` connected to it, started where the recording starts;
    ``play()`` publishes the recorded payloads, byte for byte, at their recorded pace divided by
    ``speed`` (one exception: into the private simulator the actuator setpoints name it as the
    controller they were synced to; the recorded ones name the recorded controller instance,
    which a new controller rightly ignores). With ``config`` given instead, it publishes there
    and starts no simulator: only the CLI's explicit ``--to-network`` does that.
    """

    REPLAYED = ("setpoint/joints", "setpoint/actuators", "estop")

    def __init__(self, path: str | Path, *, speed: float = 1.0, endpoint: str | None = None,
                 config: zenoh.Config | None = None, robot: str | None = None):
        from . import load_robot

        if not speed > 0:
            raise ValueError("speed must be > 0")
        self.recording = read_recording(path)
        robot = robot or self.recording.robot
        if robot is None:
            raise ValueError(f"{path}: no hydroarm metadata; say which robot (--robot)")
        self.arm = load_robot(robot)
        self.speed = float(speed)
        self.private = config is None
        self.endpoint = endpoint or _free_loopback_endpoint()
        self._config = config
        prefix = bus.key(self.arm.id, "")
        wanted = {prefix + k for k in self.REPLAYED}
        self.items = sorted(((m.publish_time, c.topic, m.data) for c, m in
                             self.recording.messages if c.topic in wanted),
                            key=lambda item: item[0])
        self.sim = None
        self.states: list[dict] = []
        self._session: zenoh.Session | None = None

    @property
    def setpoints(self) -> list[dict]:
        """The recorded ``setpoint/joints`` messages that will be replayed."""
        topic = bus.key(self.arm.id, "setpoint/joints")
        return [json.loads(d) for _, t, d in self.items if t == topic]

    def start(self, timeout: float = 10.0) -> Replayer:
        from .sim import SimulatedController

        if self.private:
            cfg = bus.session_config(listen=[self.endpoint], connect=[])
        else:
            cfg = self._config
        self._session = s = bus.open_session(cfg)
        self._pubs = {t: bus.publisher(s, t) for t in {t for _, t, _ in self.items}}
        self._state_sub = s.declare_subscriber(bus.key(self.arm.id, "state"), self._on_state)
        if self.private:
            first = self.setpoints[0]["position"] if self.setpoints else None
            self.sim = SimulatedController(
                self.arm, bus.session_config(listen=[], connect=[self.endpoint]),
                q0=None if first is None else np.asarray(first, dtype=float)).start()
            deadline = time.monotonic() + timeout
            while not self.states and time.monotonic() < deadline:
                time.sleep(0.01)
            if not self.states:
                raise RuntimeError("the private simulator did not come up")
            self.items = [(stamp, topic, self._for_private_sim(topic, data))
                          for stamp, topic, data in self.items]
        return self

    def _for_private_sim(self, topic: str, data: bytes) -> bytes:
        if topic != bus.key(self.arm.id, "setpoint/actuators"):
            return data
        msg = json.loads(data)
        if msg.get("controller") is None:
            return data
        msg["controller"] = self.sim.instance
        return json.dumps(msg, separators=(",", ":")).encode()

    def _on_state(self, sample: zenoh.Sample) -> None:
        with contextlib.suppress(ValueError):
            self.states.append(bus.decode(sample.payload.to_bytes()))

    def play(self, progress: Callable[[float, float, int], None] | None = None,
             progress_every_s: float = 1.0) -> int:
        """Publish every item at its pace; ``progress(t, duration, sent)`` now and then."""
        if not self.items:
            return 0
        t0 = self.items[0][0]
        duration = (self.items[-1][0] - t0) / 1e9
        start = time.perf_counter()
        next_report = 0.0
        for sent, (stamp, topic, data) in enumerate(self.items):
            due = (stamp - t0) / 1e9 / self.speed
            delay = start + due - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            self._pubs[topic].put(data)
            if progress is not None and due >= next_report:
                progress((stamp - t0) / 1e9, duration, sent)
                next_report = due + progress_every_s
        if progress is not None:
            progress(duration, duration, len(self.items))
        return len(self.items)

    def stop(self) -> None:
        if self.sim is not None:
            self.sim.stop()
            self.sim = None
        if self._session is not None:
            self._state_sub.undeclare()
            for p in self._pubs.values():
                p.undeclare()
            self._session.close()
            self._session = None

    def __enter__(self) -> Replayer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def iter_setpoints(rec: Recording, robot: str) -> Iterator[dict]:
    """The recorded ``setpoint/joints`` messages of ``robot``, in order of ``seq``."""
    yield from sorted(rec.on(bus.key(robot, "setpoint/joints")), key=lambda m: m["seq"])
