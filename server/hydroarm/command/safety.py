"""The safety envelope inside the authority: targets checked along their motion, the speed
guard every tick, and the scene (ground, keep-out zones) swapped atomically.

``Safety`` belongs to the ``Commander`` (pure: no I/O, no threads, time passed in). Checking a
motion has a cheap part and an expensive one, so that the stream never holds its lock for the
expensive one:

* ``check(q_to, path)`` (under the lock) takes a snapshot: the envelope of the current scene,
  its version, where the arm is commanded now;
* ``PathCheck.run()`` (anywhere, no lock: the kernels run without the GIL) samples the motion
  (the straight actuator-space line the generator follows from rest, or the self-motion
  samples an elbow move gives) and checks it (``Envelope.check_path``);
* ``refusal(check, ...)`` (under the lock) reads the verdict, or checks again if the scene
  changed in between.

The rules (``Envelope.check_path``): a pair clear of its margin where the motion starts must
stay clear of it along the whole motion and at its end; a pair already inside its margin (a
scene the arm violates) must not get closer, so backing out is allowed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..envelope import Assessment, Collision, Envelope, Scene, full_speed, sample_segment
from ..envelope.kernel import BIG
from ..envelope.speed import DEFAULT_MARGIN, DEFAULT_SELF_MARGIN
from ..motion import Tracker
from .reasons import Code

#: Largest joint step (rad) between two samples of a checked motion.
MAX_STEP = 0.01
#: An interval flagged between samples is cut into this many, at most this many times.
REFINE_SPLIT = 8
REFINE_ROUNDS = 24
#: Zone distances in the status are exact below this (m).
STATUS_INFLUENCE = 2.0


def describe(c: Collision, where: str) -> str:
    """``collision: link_6_wrist_yaw with zone 'truck' (clearance 0.0312 m < margin 0.050 m)
    at the target``."""
    if c.already_violated:
        detail = (f"inside the {c.margin:.3f} m margin from the start, and getting closer: "
                  f"{c.distance:.4f} m")
    elif c.distance < 0:
        detail = f"penetration {-c.distance:.4f} m"
    else:
        detail = f"clearance {c.distance:.4f} m < margin {c.margin:.3f} m"
    return f"collision: {c.body_a} with {c.body_b} ({detail}) {where}"


def refined_check(env: Envelope, qs: np.ndarray, margin: float, self_margin: float,
                  rounds: int = REFINE_ROUNDS) -> tuple[Collision | None, np.ndarray]:
    """``env.check_path`` with the intervals it flags between samples sampled finer.

    Between two samples the path rule is a bound, (d_i + d_i+1 - travel) / 2, loose by up to
    half the travel: a pair clear at both samples can be flagged, e.g. one that starts just
    above its margin and moves away (the arm stopped by the speed guard, backing out). Such an
    interval is cut into ``REFINE_SPLIT`` pieces and checked again, which shrinks the travel,
    until the samples themselves break the rule, the interval is tiny, or ``rounds`` are
    spent (the flag then stands: the check stays conservative). Returns the verdict and the
    samples it ended with."""
    arm = env.arm
    for _ in range(rounds):
        hit = env.check_path(qs, margin, self_margin)
        if hit is None:
            return None, qs
        at_samples = env.check_path(qs[:hit.index + 1], margin, self_margin, swept=False)
        if at_samples is not None:
            return at_samples, qs  # a sample breaks it: no finer look changes that
        a, b = qs[hit.index - 1], qs[hit.index]
        gap = float(np.max(np.abs(b - a)))
        if gap < 1e-4:
            return hit, qs
        try:
            mids = sample_segment(arm, a, b, gap / REFINE_SPLIT)[1:-1]
        except ValueError:
            return hit, qs
        qs = np.vstack([qs[:hit.index], mids, qs[hit.index:]])
    return env.check_path(qs, margin, self_margin), qs


@dataclass
class PathCheck:
    """One motion to check: a snapshot taken under the lock, ``run`` anywhere."""

    envelope: Envelope
    scene_version: int
    q_from: np.ndarray
    q_to: np.ndarray
    margin: float
    self_margin: float
    path: np.ndarray | None = None  # given samples (an elbow move's self-motion), else a line
    end: Collision | None = None
    on_the_way: Collision | None = None
    samples: int = 0
    done: bool = False

    def run(self) -> PathCheck:
        """Check the end configuration, then the motion (pure; the expensive part)."""
        env, arm = self.envelope, self.envelope.arm
        ends = np.stack([self.q_from, self.q_to])
        self.end = env.check_path(ends, self.margin, self.self_margin, swept=False)
        if self.end is None:
            if self.path is not None:
                qs = np.vstack([self.q_from[None], np.asarray(self.path, dtype=float),
                                self.q_to[None]])
            else:
                try:
                    qs = sample_segment(arm, self.q_from, self.q_to, MAX_STEP)
                except ValueError:  # leaves the actuators' reach: only the ends count
                    qs = ends
            self.on_the_way, qs = refined_check(env, qs, self.margin, self.self_margin)
            self.samples = len(qs)
        self.done = True
        return self

    @property
    def collision(self) -> Collision | None:
        return self.end or self.on_the_way

    def outcome(self) -> tuple[Code, str] | None:
        """The refusal (code, detail) this check says, or None if the motion is clear."""
        c = self.collision
        if c is None:
            return None
        if c.already_violated:
            where = "at the target" if self.end is not None else "on the way"
            return Code.DEEPENS_VIOLATION, describe(c, where)
        if self.end is not None:
            return Code.COLLISION, describe(c, "at the target")
        share = c.index / max(self.samples - 1, 1)
        return Code.PATH_COLLISION, describe(c, f"on the way, {100 * share:.0f} % along")


@dataclass
class PreparedScene:
    """A scene validated and compiled (``Safety.prepare_scene``, no lock), ready to swap in."""

    scene: Scene
    envelope: Envelope
    from_version: int
    error: str | None = None


@dataclass
class Safety:
    """The envelope the Commander checks against, and the tracker's speed guard."""

    envelope: Envelope
    tracker: Tracker
    margin: float = DEFAULT_MARGIN
    self_margin: float = DEFAULT_SELF_MARGIN
    version: int = 0
    last: Assessment | None = None  # the guard's verdict on the last tick that moved
    slowed_ticks: int = 0
    stopped_ticks: int = 0
    _max_velocity: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.margin >= 0 or not self.self_margin >= 0:
            raise ValueError("envelope margins must be >= 0 m")
        self._max_velocity = np.asarray(self.envelope.arm.max_velocity, dtype=float)
        self.tracker.guard = self.speed_scale

    @property
    def scene(self) -> Scene:
        return self.envelope.scene

    # -- the per-tick hook --------------------------------------------------------------------
    def speed_scale(self, q: np.ndarray, direction: np.ndarray) -> float:
        """``Tracker.guard``: the speed law at q for a full-speed motion along direction."""
        a = self.envelope.assess(q, full_speed(direction, self._max_velocity), self.margin,
                                 self.self_margin)
        self.last = a
        if a.scale < 1.0:
            self.slowed_ticks += 1
            if a.scale <= 0.0:
                self.stopped_ticks += 1
        return a.scale

    # -- checking a motion --------------------------------------------------------------------
    def check(self, q_to: np.ndarray, path: np.ndarray | None = None) -> PathCheck:
        """The snapshot of a motion from the commanded joints now to q_to (cheap: under the
        lock); ``path``: samples between them (an elbow move's self-motion)."""
        return PathCheck(self.envelope, self.version, np.array(self.tracker.joints, float),
                         np.asarray(q_to, dtype=float), self.margin, self.self_margin,
                         None if path is None else np.asarray(path, dtype=float))

    def refusal(self, q_to: np.ndarray, check: PathCheck | None,
                path: np.ndarray | None = None) -> tuple[Code, str] | None:
        """The verdict on the motion to q_to: (code, detail) to refuse it, None if clear. Uses
        ``check`` if it was run against this scene for this target; else checks now."""
        q_to = np.asarray(q_to, dtype=float)
        if (check is None or not check.done or check.scene_version != self.version
                or check.q_to.shape != q_to.shape or np.abs(check.q_to - q_to).max() > 1e-9):
            check = self.check(q_to, path).run()
        return check.outcome()

    # -- the scene ----------------------------------------------------------------------------
    def prepare_scene(self, data) -> PreparedScene:
        """Validate and compile a scene (a dict of the REST shape, or a Scene); pure, no lock.
        ``error`` says what is wrong (the field first) if it is malformed."""
        try:
            scene = data if isinstance(data, Scene) else Scene.from_dict(data)
        except ValueError as exc:
            return PreparedScene(Scene(), self.envelope, self.version, str(exc))
        return PreparedScene(scene, self.envelope.with_scene(scene), self.version)

    def set_scene(self, prepared: PreparedScene) -> str:
        """Swap the prepared scene in (under the lock); what it means for the arm, in words.

        A scene the commanded configuration already violates is accepted: from then on only
        motions that increase the clearance of the violated pairs are allowed."""
        env = prepared.envelope
        if prepared.from_version != self.version:  # another scene came in between: recompile
            env = self.envelope.with_scene(prepared.scene)
        self.envelope = env
        self.version += 1
        self.last = None
        c = env.clearance(self.tracker.joints)
        zones = len(prepared.scene.zones)
        text = f"scene {self.version}: ground at {prepared.scene.ground_z:g} m, {zones} zone" + (
            "" if zones == 1 else "s")
        m = self.margin if c.body_b == "ground" or c.body_b.startswith("zone ") else \
            self.self_margin
        if c.distance < m:
            text += (f"; the arm is already within the margin ({c.describe()}): only motions "
                     "that increase the clearance are allowed")
        return text

    # -- status -------------------------------------------------------------------------------
    def status(self, q: np.ndarray) -> dict:
        """The least clearance at q to the ground and the zones, and between the arm's own
        bodies (each with its pair and margin), the guard's verdict this tick (compiled, tens
        of us; the stream sends it with its status). Exact below ``STATUS_INFLUENCE``; a zone
        further away may show a lower bound above it."""
        env = self.envelope
        d = env.distances(q, influence=STATUS_INFLUENCE)[0]
        is_env = env.pair_is_environment
        scale = float(self.tracker.gen.speed_scale)  # 1 unless this tick's motion is slowed
        last = self.last if scale < 1.0 else None

        def least(mask: np.ndarray, margin: float) -> dict | None:
            rows = np.flatnonzero(mask & (d < 0.5 * BIG))
            if not len(rows):
                return None
            k = int(rows[np.argmin(d[rows])])
            a, b = env.pair_names[k]
            return {"distance": float(d[k]), "body_a": a, "body_b": b, "margin": margin,
                    "within_margin": bool(d[k] < margin)}

        out = {"environment": least(is_env, self.margin),
               "self": least(~is_env, self.self_margin)}
        nearest = out["environment"] or {"distance": None, "body_a": None, "body_b": None,
                                         "margin": self.margin, "within_margin": False}
        return {
            **nearest, **out,
            "speed_scale": scale,
            "limiting": None if last is None else {
                "body_a": last.body_a, "body_b": last.body_b, "distance": last.distance,
                "closing_speed": last.closing_speed},
            "scene_version": self.version, "zones": len(env.scene.zones),
            "ground_z": env.scene.ground_z,
            "env_margin": self.margin, "self_margin": self.self_margin,
            "slowed_ticks": self.slowed_ticks, "stopped_ticks": self.stopped_ticks,
        }
