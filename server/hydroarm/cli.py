"""Command line: ``hydroarm serve | sim | plot | ik | router | record | replay | foxglove``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _cmd_plot(args: argparse.Namespace) -> int:
    from . import load_robot
    from .plots import plot_workspace, plot_wrist_limits

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    hrm7 = load_robot("hrm7")
    written.append(plot_wrist_limits(hrm7, out / "hrm7_wrist_yaw_limits.png"))
    for name in ("hrm7", "hydm6"):
        written.append(plot_workspace(load_robot(name), out / f"{name}_workspace.png",
                                      samples=args.samples))
    for p in written:
        print(p)
    return 0


def _cmd_ik(args: argparse.Namespace) -> int:
    """One IK query from the command line, for scripts and a quick look."""
    import numpy as np

    from . import PoseError, load_robot
    from .kinematics.rotations import pose_from_position

    arm = load_robot(args.robot)
    try:
        if args.joints is not None:
            T = arm.fk(np.asarray(args.joints, dtype=float))
        else:
            T = pose_from_position(args.position, quaternion=args.quaternion, zyz=args.zyz)
        sols = arm.ik(T, args.elbow)
    except (PoseError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({
        "robot": arm.id,
        "reachable": len(sols) > 0,
        "solutions": [{"joints": s.tolist(), "actuators": arm.actuators(s).tolist()}
                      for s in sols],
    }, indent=2))
    return 0


def _cmd_urdf(args: argparse.Namespace) -> int:
    """Write the URDF and its meshes; print the URDF's path."""
    from . import load_robot
    from .urdf import write_urdf

    print(write_urdf(load_robot(args.robot), args.out, mesh_uri_prefix=args.mesh_uri_prefix))
    return 0


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(prog="hydroarm", description=__doc__)
    parser.add_argument("--version", action="version", version=f"hydroarm {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("plot", help="write the wrist-limit and workspace pictures to PNG")
    p.add_argument("--out", default="docs/img", help="output folder (default docs/img)")
    p.add_argument("--samples", type=int, default=400_000,
                   help="Monte Carlo configurations for the workspace")
    p.set_defaults(func=_cmd_plot)

    p = sub.add_parser("ik", help="solve IK for one pose and print every solution as JSON")
    p.add_argument("--robot", default="hrm7")
    p.add_argument("--position", type=float, nargs=3, metavar=("X", "Y", "Z"))
    g = p.add_mutually_exclusive_group()
    g.add_argument("--quaternion", type=float, nargs=4, metavar=("W", "X", "Y", "Z"))
    g.add_argument("--zyz", type=float, nargs=3, metavar=("ALPHA", "BETA", "GAMMA"))
    p.add_argument("--joints", type=float, nargs="+", help="solve the pose of these joints")
    p.add_argument("--elbow", type=float, default=None, help="hrm7 elbow height z4 (m)")
    p.set_defaults(func=_cmd_ik)

    p = sub.add_parser("urdf", help="write <robot>.urdf and its STL meshes (ROS robot description)")
    p.add_argument("--robot", default="hrm7", help="hrm7, hydm6 or a model file path")
    p.add_argument("--out", default=".", help="output folder (default: the current one)")
    p.add_argument("--mesh-uri-prefix", default="meshes/",
                   help="how the URDF names the mesh folder, e.g. package://my_pkg/meshes/ "
                        "(default meshes/, relative to the URDF)")
    p.set_defaults(func=_cmd_urdf)

    from .app import add_commands
    from .cli_tools import add_commands as add_tool_commands  # router, record, replay, foxglove

    add_commands(sub)
    add_tool_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
