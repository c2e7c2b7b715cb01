"""Zenoh key expressions: everything of one robot lives under ``hydroarm/<robot>/``."""

from __future__ import annotations

PREFIX = "hydroarm"


def key(robot: str, name: str) -> str:
    """``hydroarm/<robot>/<name>``."""
    return f"{PREFIX}/{robot}/{name}"
