"""Domain exceptions, mapped to gRPC status codes in exactly one place.

Each exception subclasses the built-in that fits it (so core code that never
imports grpc can raise and catch them naturally) and carries the gRPC status code
name the service chassis (:mod:`eyegrasp.service`) maps it to. Messages say what
is wrong and what to fix.
"""

from __future__ import annotations


class EyegraspError(Exception):
    """Base of every domain error. ``code`` names a ``grpc.StatusCode`` member."""

    code: str = "INTERNAL"


class InvalidArgument(EyegraspError, ValueError):
    """The request itself is wrong (shape, range, NaN, unknown name)."""

    code = "INVALID_ARGUMENT"


class FailedPrecondition(EyegraspError, RuntimeError):
    """The request is well formed but the system is not in a state to serve it."""

    code = "FAILED_PRECONDITION"


class Unavailable(EyegraspError, ConnectionError):
    """A backend (device, simulator, other service) cannot be reached."""

    code = "UNAVAILABLE"


class NotFound(EyegraspError, LookupError):
    """A named thing (cloud id, model, design id) does not exist."""

    code = "NOT_FOUND"


class DeadlineExceeded(EyegraspError, TimeoutError):
    """An operation did not finish in its time budget."""

    code = "DEADLINE_EXCEEDED"


class Unimplemented(EyegraspError, NotImplementedError):
    """The method exists in the contract but this backend does not offer it."""

    code = "UNIMPLEMENTED"


class ResourceExhausted(EyegraspError, RuntimeError):
    """A size or rate limit was exceeded (oversized cloud, too many requests)."""

    code = "RESOURCE_EXHAUSTED"


class Aborted(EyegraspError, RuntimeError):
    """The operation was interrupted (stop, cancel, protective stop mid-motion)."""

    code = "ABORTED"


class ConfigError(InvalidArgument):
    """The cell configuration is malformed (unknown key, wrong type, bad value)."""
