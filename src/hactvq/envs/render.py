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
    """

    shadows: bool = False
    multisamples: int = 0

    def __post_init__(self):
        if not isinstance(self.shadows, bool):
            raise ValueError(f"render.shadows must be a bool, got {self.shadows!r}")
        if int(self.multisamples) != self.multisamples or self.multisamples < 0:
            raise ValueError(f"render.multisamples must be an int >= 0, got {self.multisamples!r}")

    def as_dict(self) -> dict[str, Any]:
        """Plain dict of the settings (round-trips through :meth:`from_dict`)."""
        return {"shadows": self.shadows, "multisamples": int(self.multisamples)}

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
        """Apply to a freshly loaded model, before its first render (GL context creation)."""
        model = physics.model
        if not self.shadows:
            model.light_castshadow[:] = 0
        model.vis.quality.offsamples = int(self.multisamples)


def render_backend_info() -> dict[str, str]:
    """The GL backend in use (record next to :meth:`RenderSettings.as_dict`)."""
    return {"mujoco_gl": os.environ.get("MUJOCO_GL", "")}
