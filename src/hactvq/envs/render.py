"""Fixed camera render settings, recorded with every data set so eval renders identically."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from typing import Any

DEFAULT_IMAGE_HW = (480, 640)
"""Image size used when cameras are asked for without a size (ACT / gym-aloha's native)."""


@dataclasses.dataclass(frozen=True)
class RenderSettings:
    """How cameras render. The defaults are the fast CPU settings (~10x faster than the scene's).

    shadows: keep the scene's shadow-casting lights (False: no light casts a shadow).
    multisamples: MSAA samples of the offscreen buffer (the scene asks for 4; 0 = off).
    fovy: vertical field of view in degrees per camera name, replacing the scene's (gym-aloha's
        top camera: 78); a narrower one zooms onto the table, so a small image still shows the
        cube over several pixels.
    mesh_detail: fraction in (0, 1] of their triangles the drawn meshes keep (1: the scene's
        meshes, frames as they always were). Below 1 the cameras draw quadric-decimated copies
        and the colliding geoms keep the original meshes, so the physics is byte-identical
        (envs/meshes.py); a frame costs about its triangles on a CPU rasteriser (envs/bench.py).
    """

    shadows: bool = False
    multisamples: int = 0
    fovy: Mapping[str, float] | tuple[tuple[str, float], ...] = ()  # kept as sorted pairs
    mesh_detail: float = 1.0

    def __post_init__(self):
        if not isinstance(self.shadows, bool):
            raise ValueError(f"render.shadows must be a bool, got {self.shadows!r}")
        if int(self.multisamples) != self.multisamples or self.multisamples < 0:
            raise ValueError(f"render.multisamples must be an int >= 0, got {self.multisamples!r}")
        pairs = self.fovy.items() if isinstance(self.fovy, Mapping) else self.fovy
        # sorted (name, degrees) pairs: hashable, so a settings object keys the sim cache
        object.__setattr__(self, "fovy", tuple(sorted((str(c), float(v)) for c, v in pairs)))
        for cam, deg in self.fovy:
            if not 0 < deg < 180:
                raise ValueError(f"render.fovy.{cam} must be in (0, 180) degrees, got {deg!r}")
        if isinstance(self.mesh_detail, bool) or not 0 < float(self.mesh_detail) <= 1:
            raise ValueError(f"render.mesh_detail must be in (0, 1], got {self.mesh_detail!r}")
        object.__setattr__(self, "mesh_detail", float(self.mesh_detail))

    def as_dict(self) -> dict[str, Any]:
        """Plain dict of the settings (round-trips through :meth:`from_dict`)."""
        return {
            "shadows": self.shadows,
            "multisamples": int(self.multisamples),
            "fovy": dict(self.fovy),
            "mesh_detail": self.mesh_detail,
        }

    @staticmethod
    def from_dict(d: Mapping[str, Any] | RenderSettings | None) -> RenderSettings:
        if d is None:
            return RenderSettings()
        if isinstance(d, RenderSettings):
            return d
        known = {f.name for f in dataclasses.fields(RenderSettings)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown render setting(s) {sorted(unknown)}; valid: {sorted(known)}")
        return RenderSettings(**dict(d))

    def apply(self, physics) -> None:
        """Apply to a freshly loaded model, before its first render (GL context creation).
        ``mesh_detail`` is not applied here: it changes the scene loaded (envs/sim.py)."""
        model = physics.model
        if not self.shadows:
            model.light_castshadow[:] = 0
        model.vis.quality.offsamples = int(self.multisamples)
        for cam, deg in self.fovy:
            try:
                model.cam_fovy[model.name2id(cam, "camera")] = deg
            except Exception:  # dm_control raises its own error type for an unknown name
                raise ValueError(f"render.fovy: no camera {cam!r} in the scene") from None


def render_backend_info() -> dict[str, str]:
    """The GL backend in use (record next to :meth:`RenderSettings.as_dict`)."""
    return {"mujoco_gl": os.environ.get("MUJOCO_GL", "")}
