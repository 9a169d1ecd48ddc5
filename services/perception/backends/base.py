"""The frame-source interface shared by the sim, fake, recorded and realsense sources."""

from __future__ import annotations

from typing import Protocol

from services.perception.frame import Frame
from services.perception.pipeline import ChopBox


class Source(Protocol):
    #: "sim", "fake", "recorded:<path>", "realsense:<serial>"
    name: str

    def grab(self) -> Frame:
        """One frame. Raises Unavailable when the camera/simulator cannot be reached,
        InvalidArgument for an unknown camera, FailedPrecondition for a bad frame."""
        ...

    def workspace(self) -> ChopBox | None:
        """The cell's workspace crop if the source knows it (sim scene), else None."""
        ...

    def close(self) -> None: ...
