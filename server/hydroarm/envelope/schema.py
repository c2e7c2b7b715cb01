"""Pydantic models of the scene REST body, for ``GET/PUT /api/scene``.

Mount as ``@app.put("/api/scene") def put_scene(body: SceneBody): scene = body.to_scene()``
and ``response_model=SceneBody`` on the GET (``SceneBody.from_scene(scene)``). FastAPI then
answers malformed geometry with 422, the field in ``detail[].loc`` (``["body", "zones", 2,
"box", "size", 1]``) and in the message (``zones[2].box.size[1]: must be > 0``); a duplicate
name or a zone with no or two shapes answers the same way. The checks are those of
``Scene.from_dict``, which ``to_scene`` runs again (it is the one source of truth).
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from .scene import MAX_COORDINATE, MAX_ZONES, Scene

Coordinate = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_COORDINATE,
                                    le=MAX_COORDINATE)]
Length = Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=MAX_COORDINATE)]
Vector = Annotated[list[Coordinate], Field(min_length=3, max_length=3)]
Sizes = Annotated[list[Length], Field(min_length=3, max_length=3)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class BoxShape(_Strict):
    center: Vector = Field(description="centre in the base frame, m")
    size: Sizes = Field(description="full edge lengths along x, y, z, m")


class SphereShape(_Strict):
    center: Vector
    radius: Length


class CylinderShape(_Strict):
    center: Vector = Field(description="centre of the vertical cylinder (mid height), m")
    radius: Length
    height: Length


class ZoneBody(_Strict):
    """One keep-out zone: a name and exactly one of box, sphere, cylinder."""

    name: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[^\x00-\x1f]+$")]
    box: BoxShape | None = None
    sphere: SphereShape | None = None
    cylinder: CylinderShape | None = None

    @model_validator(mode="after")
    def _one_shape(self) -> ZoneBody:
        shapes = [k for k in ("box", "sphere", "cylinder") if getattr(self, k) is not None]
        if len(shapes) != 1:
            raise ValueError(f"needs exactly one shape of box, sphere, cylinder, got "
                             f"{len(shapes)}")
        return self


class SceneBody(_Strict):
    """The scene: ground height (m, base frame) and keep-out zones with unique names."""

    ground_z: Coordinate = 0.0
    zones: Annotated[list[ZoneBody], Field(max_length=MAX_ZONES)] = []

    @field_validator("zones")
    @classmethod
    def _unique_names(cls, zones: list[ZoneBody]) -> list[ZoneBody]:
        seen: dict[str, int] = {}
        for i, z in enumerate(zones):
            if z.name in seen:
                raise ValueError(f"zones[{i}].name: duplicate name {z.name!r} (also "
                                 f"zones[{seen[z.name]}])")
            seen[z.name] = i
        return zones

    def to_scene(self) -> Scene:
        return Scene.from_dict(self.model_dump(exclude_none=True))

    @classmethod
    def from_scene(cls, scene: Scene) -> SceneBody:
        return cls.model_validate(scene.to_dict())
