"""``python -m hydroarm.envelope``: fit the collision tables, draw them, check a scene.

* ``fit --robot hrm7``: print the ``[collision]`` tables for the model file (append them to
  ``server/hydroarm/models/hrm7.toml`` in place of the old ones);
* ``picture --robot hrm7 [--out docs/img/envelope_hrm7.png]``: the capsules over the meshes;
* ``check --robot hrm7 --scene site.toml [--joints ...]``: the clearance at home (or given
  joints, degrees) in a scene file, and whether some pair is inside its margin (exit 1).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from ..robot import load_robot


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hydroarm.envelope", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    fit = sub.add_parser("fit", help="print the [collision] tables fitted to the meshes")
    fit.add_argument("--robot", default="hrm7")
    pic = sub.add_parser("picture", help="draw the capsules over the meshes (PNG)")
    pic.add_argument("--robot", default="hrm7")
    pic.add_argument("--out", type=Path, default=None)
    chk = sub.add_parser("check", help="clearance of a configuration in a scene file")
    chk.add_argument("--robot", default="hrm7")
    chk.add_argument("--scene", type=Path, default=None)
    chk.add_argument("--joints", type=float, nargs="+", default=None, help="degrees")
    chk.add_argument("--margin", type=float, default=0.05)
    args = parser.parse_args(argv)
    arm = load_robot(args.robot)
    if args.command == "fit":
        from .fit import collision_toml, fit_collision

        sys.stdout.write(collision_toml(arm, fit_collision(arm, report=True)))
        return 0
    if args.command == "picture":
        from .plot import capsule_picture

        out = args.out or Path("docs/img") / f"envelope_{arm.id}.png"
        capsule_picture(arm, out)
        print(out)
        return 0
    from .kernel import Envelope
    from .scene import Scene, SceneError

    try:
        scene = Scene.from_toml(args.scene) if args.scene else Scene()
    except SceneError as exc:
        print(f"scene: {exc}", file=sys.stderr)
        return 2
    q = arm.home if args.joints is None else [math.radians(v) for v in args.joints]
    env = Envelope(arm, scene)
    c = env.clearance(q)
    worst = env.assess(q, [0.0] * arm.dof, margin=args.margin)  # the pair nearest its margin
    print(f"{arm.id}: nearest pair {c.body_a} to {c.body_b}: {c.distance:.4f} m")
    print(f"{arm.id}: nearest its margin: {worst.body_a} to {worst.body_b}: "
          f"{worst.distance:.4f} m, margin {worst.margin:.3f} m: "
          f"{'INSIDE' if worst.violated else 'clear'}")
    return 1 if worst.violated else 0


if __name__ == "__main__":
    sys.exit(main())
