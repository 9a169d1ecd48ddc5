"""Call handles: what every ``Cell`` method returns.

A handler of the state machine never blocks inside a service call: it *starts* a call
(which already carries its own deadline), and the machine *polls* it with ``wait`` until
the state's deadline and *cancels* it when the state times out. A ``Call`` is the small
interface that makes this uniform over gRPC futures and scripted fakes:

- ``wait(timeout) -> bool``  block at most ``timeout`` seconds; True when finished;
- ``result()``               the converted value, or raises ``CallError``;
- ``cancel()``               best effort (a cancelled arm motion stops the arm, see arm.proto);
- ``name``, ``started``, ``finished``  for per-call timing (orchestration overhead).

No module here imports grpc: ``grpc_cell`` adapts ``grpc.Future`` to this interface.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any, Generic, Protocol, TypeVar

T = TypeVar("T")
T_co = TypeVar("T_co", covariant=True)

Clock = Callable[[], float]

#: The error codes of a capture that found nothing of the class asked for (perception's
#: FailedPrecondition "no ... detected", NotFound): an outcome of the scene, not a fault.
NOTHING_DETECTED = ("FAILED_PRECONDITION", "NOT_FOUND")


class CallError(RuntimeError):
    """A call finished with an error.

    ``code`` is the gRPC status name ("UNAVAILABLE", "DEADLINE_EXCEEDED",
    "INVALID_ARGUMENT", "FAILED_PRECONDITION", "CANCELLED", ...) or "INTERNAL" for
    anything else; ``call`` names the call, e.g. "arm.MoveJ".
    """

    def __init__(self, call: str, code: str, message: str) -> None:
        super().__init__(f"{call}: {code}: {message}")
        self.call = call
        self.code = code
        self.message = message


class Call(Protocol[T_co]):
    name: str
    started: float
    finished: float | None

    def wait(self, timeout: float) -> bool: ...

    def result(self) -> T_co: ...

    def cancel(self) -> None: ...


class FutureCall(Generic[T]):
    """Adapts anything with ``add_done_callback``/``result``/``cancel`` (a ``grpc.Future``
    or a ``concurrent.futures.Future``) to ``Call``; ``convert`` maps the raw response,
    ``map_error`` maps an exception to ``CallError``."""

    def __init__(
        self,
        name: str,
        future: Any,
        convert: Callable[[Any], T],
        map_error: Callable[[str, BaseException], CallError],
        clock: Clock = time.monotonic,
    ) -> None:
        self.name = name
        self.started = clock()
        self.finished: float | None = None
        self._future = future
        self._convert = convert
        self._map_error = map_error
        self._clock = clock
        self._event = threading.Event()
        future.add_done_callback(self._on_done)

    def _on_done(self, _future: Any) -> None:
        self.finished = self._clock()
        self._event.set()

    def wait(self, timeout: float) -> bool:
        return self._event.wait(max(0.0, timeout))

    def result(self) -> T:
        if not self._event.is_set():
            raise RuntimeError(f"{self.name}: result() before the call finished")
        try:
            raw = self._future.result()
        except BaseException as exc:  # grpc.RpcError, CancelledError, ...
            raise self._map_error(self.name, exc) from exc
        return self._convert(raw)

    def cancel(self) -> None:
        self._future.cancel()


class DoneCall(Generic[T]):
    """A call that has already finished (with a value or a ``CallError``)."""

    def __init__(self, name: str, value: T | None = None, error: CallError | None = None,
                 clock: Clock = time.monotonic) -> None:
        self.name = name
        self.started = clock()
        self.finished: float | None = self.started
        self._value = value
        self._error = error

    def wait(self, timeout: float) -> bool:
        return True

    def result(self) -> T:
        if self._error is not None:
            raise self._error
        return self._value  # type: ignore[return-value]

    def cancel(self) -> None:
        return None


def wait_result(call: Call[T], timeout: float) -> T:
    """The call's result, waiting at most ``timeout`` s: on timeout the call is cancelled
    and DEADLINE_EXCEEDED raised; on Ctrl-C (any BaseException while waiting) the call is
    cancelled before the interrupt propagates (a motion's cancelled call stops the arm,
    or is refused if the arm has not started it: docs/arm.md)."""
    try:
        done = call.wait(timeout)
    except BaseException:
        call.cancel()
        raise
    if not done:
        call.cancel()
        raise CallError(call.name, "DEADLINE_EXCEEDED", f"not finished within {timeout:g} s")
    return call.result()
