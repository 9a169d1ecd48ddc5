"""Zenoh sessions and key expressions for the cell.

Sessions run in peer mode with no router by default (embedded), loopback only,
scouting off: each process listens on its own endpoint from the cell config and
connects to every other configured endpoint (a small full mesh on 127.0.0.1).
A router or other hosts are configuration (``zenoh.mode = "client"``,
``zenoh.connect = [...]``), not code. Keys live under ``eyegrasp/<cell>/...``.
Payloads are the protobuf messages of ``protos/`` serialised with
``SerializeToString``.
"""

from __future__ import annotations

import json
from typing import Any

import zenoh

from eyegrasp.config import CellConfig, ZenohConfig
from eyegrasp.errors import ConfigError

# Retry quickly while the other peers are still starting; without it matching can
# take ~3.5 s (shared/notes/middleware.md).
_RETRY = {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}


def key(cell: str, *parts: str) -> str:
    """Key expression ``eyegrasp/<cell>/<parts...>``; parts must be non-empty chunks."""
    chunks = [cell, *parts]
    for c in chunks:
        if not c or any(ch in c for ch in "/*$?#") :
            raise ConfigError(f"invalid key-expression chunk {c!r} (no '/', '*', '$', '?', '#')")
    return "/".join(["eyegrasp", *chunks])


def key_pattern(cell: str, *parts: str) -> str:
    """Like :func:`key`, but the last parts may be ``*`` or ``**`` wildcards."""
    fixed = [p for p in parts if p not in ("*", "**")]
    key(cell, *fixed) if fixed else key(cell)
    return "/".join(["eyegrasp", cell, *parts])


def config_json(zcfg: ZenohConfig, process: str | None) -> dict[str, Any]:
    """The Zenoh JSON5 config of process ``process`` (a name in ``zcfg.endpoints``)."""
    listen = [zcfg.endpoints[process]] if process and process in zcfg.endpoints else []
    connect = [ep for name, ep in sorted(zcfg.endpoints.items()) if name != process]
    connect += [ep for ep in zcfg.connect if ep not in connect]
    cfg: dict[str, Any] = {
        "mode": zcfg.mode,
        "listen": {"endpoints": listen},
        "connect": {"endpoints": connect, "retry": _RETRY},
        "scouting": {
            "multicast": {"enabled": zcfg.multicast_scouting},
            "gossip": {"enabled": False},
        },
        "transport": {"shared_memory": {"enabled": zcfg.shared_memory}},
    }
    if zcfg.mode == "client" and not connect:
        raise ConfigError("zenoh.mode = 'client' needs a router endpoint in zenoh.connect")
    return cfg


def open_session(zcfg: ZenohConfig | CellConfig, process: str | None = None) -> zenoh.Session:
    """Open a Zenoh session for ``process``; use it in a ``with`` block or close it."""
    if isinstance(zcfg, CellConfig):
        zcfg = zcfg.zenoh
    if not zcfg.enabled:
        raise ConfigError("zenoh is disabled in the cell config ([zenoh] enabled = false)")
    conf = zenoh.Config.from_json5(json.dumps(config_json(zcfg, process)))
    return zenoh.open(conf)


def wait_for_matching(publisher: zenoh.Publisher, timeout: float = 10.0) -> bool:
    """Block until ``publisher`` has at least one matching subscriber (or timeout).

    Event-driven through a matching listener, never by polling with sleeps.
    """
    import threading

    matched = threading.Event()

    def on_status(status: Any) -> None:
        if status.matching:
            matched.set()

    listener = publisher.declare_matching_listener(on_status)
    try:
        status: Any = publisher.matching_status  # a MatchingStatus at run time
        if status.matching:
            return True
        return matched.wait(timeout)
    finally:
        listener.undeclare()  # type: ignore[no-untyped-call]
