"""In-process fake hand: kinematic closing on an object of configurable width (and, for
two-finger hands, opening onto an object gripped from the inside).

Time is virtual: a command advances the fake's own clock by the motion's duration
(distance / speed, ``HandSpec.full_stroke_s`` per full stroke at speed 1) and
returns the state at its end, so tests are fast and deterministic. Fault injection:
:meth:`FakeBackend.inject_fault` (device-reported fault text, motion refused),
:meth:`FakeBackend.unplug` / :meth:`FakeBackend.plug` (link down / back).
"""

from __future__ import annotations

from eyegrasp.errors import FailedPrecondition, InvalidArgument, Unavailable
from services.gripper.core import Command, GripperBackend, GripperState, HandSpec

# Current drawn while squeezing at force 1, A (the fake's motor constant).
FAKE_MAX_CURRENT_A = 1.0


class FakeBackend(GripperBackend):
    name = "fake"

    def __init__(self, spec: HandSpec, *, object_width: float = 0.0, **kw: float) -> None:
        super().__init__(spec, **kw)
        self._position = 0.0
        self._holding = False
        self._current = 0.0
        self._fault = ""
        self._plugged = True
        self._clock = 0.0
        self.commands: list[Command] = []  # every command that reached the "device"
        self._inside_width = 0.0
        self.set_object_width(object_width)

    # -- fault injection (test API) -------------------------------------------------
    def set_object_width(self, width: float) -> None:
        if not width >= 0:
            raise InvalidArgument(f"object width must be >= 0, got {width}")
        with self.lock:
            self._object_width = float(width)

    def set_inside_width(self, width: float) -> None:
        """An object gripped from the inside (a bowl's rim or bore): opening stalls when
        the aperture reaches ``width`` (0 = none)."""
        if not width >= 0:
            raise InvalidArgument(f"inside width must be >= 0, got {width}")
        with self.lock:
            self._inside_width = float(width)

    def inject_fault(self, text: str) -> None:
        with self.lock:
            self._fault = text

    def clear_fault(self) -> None:
        with self.lock:
            self._fault = ""

    def unplug(self) -> None:
        """Link down: every call raises ``Unavailable`` until :meth:`plug`."""
        self._plugged = False

    def plug(self) -> None:
        self._plugged = True

    # -- model -----------------------------------------------------------------------
    def contact_closure(self) -> float | None:
        """Closure at which the fingers touch the object (None: no object)."""
        return self.spec.closure_at_width(self._object_width)

    def _check_link(self) -> None:
        if not self._plugged:
            self._mark_lost()
            raise Unavailable("fake gripper unplugged (FakeBackend.unplug); plug it back")

    def _connect(self) -> None:
        if not self._plugged:
            raise Unavailable("fake gripper unplugged (FakeBackend.unplug); plug it back")

    def _disconnect(self) -> None:
        pass

    def _execute(self, cmd: Command, timeout: float | None) -> GripperState:
        self._check_link()
        if self._fault:
            raise FailedPrecondition(f"gripper fault: {self._fault}; clear the fault first")
        self.commands.append(cmd)
        start, target = self._position, cmd.position
        contact = self.contact_closure()
        end, holding = target, False
        inside = self.spec.closure_at_width(self._inside_width) if self.spec.has_aperture else None
        if target > start and contact is not None and start <= contact < target:
            end, holding = contact, True
        elif target < start and inside is not None and target < inside <= start:
            end, holding = inside, True  # inside grasp: the opening jaws stop on the object
        self._clock += abs(end - start) * self.spec.full_stroke_s / cmd.speed
        self._position = end
        self._holding = holding
        self._current = cmd.force * FAKE_MAX_CURRENT_A if holding else 0.0
        return self._read_state()

    def _read_state(self) -> GripperState:
        self._check_link()
        p = self._position
        return GripperState(
            kind=self.spec.kind,
            model=self.spec.model,
            position=p,
            aperture=self.spec.aperture(p),
            moving=False,
            holding=self._holding,
            current=self._current,
            fault=self._fault,
            stamp=self._clock,
        )
