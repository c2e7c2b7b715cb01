"""The safety envelope: collision geometry of the arm, a scene, clearance, speed law, paths.

Pure numpy, no I/O but reading TOML files, no threads. What is where:

* ``scene``: ``Scene`` (ground height, keep-out boxes, spheres, vertical cylinders) from a
  dict (the REST body) or a TOML file, validated (``SceneError`` names the field);
* ``schema``: the pydantic models of the REST body (``SceneBody``) for ``GET/PUT /api/scene``;
* ``kernel``: ``Envelope(arm, scene)``: ``clearance``, ``distances``, ``assess`` /
  ``speed_scale`` (the per-tick check), ``violates``, ``check_path``, ``is_allowed_motion``;
  in numpy (``compiled=False``: the reference) or, by default, on the numba kernels of
  ``compiled`` (the same geometry in loops: ~20x faster per tick);
* ``speed``: the speed law, ``full_speed``, ``sample_segment``;
* ``geometry``: the distance kernels (segment vs segment, box, sphere, vertical cylinder);
* ``fit``: capsules fitted to the meshes and the ``[collision]`` model-file tables
  (``python -m hydroarm.envelope fit --robot hrm7``); ``plot``: the picture;
* ``reference``: the same clearance query on coal or python-fcl (tests and benchmarks).
"""

from .kernel import Assessment, Clearance, Collision, Envelope
from .scene import Scene, SceneError, Zone
from .speed import DEFAULT_MARGIN, DEFAULT_SELF_MARGIN, closing_scale, full_speed, sample_segment

__all__ = ["DEFAULT_MARGIN", "DEFAULT_SELF_MARGIN", "Assessment", "Clearance", "Collision",
           "Envelope", "Scene", "SceneError", "Zone", "closing_scale", "full_speed",
           "sample_segment"]
