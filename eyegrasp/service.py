"""The service chassis shared by every eyegrasp service.

- :func:`create_server` is the server factory: binds 127.0.0.1 by default (port 0
  in tests), registers gRPC health (NOT_SERVING until the backend says ready) and
  reflection, checks each call's credential against the access table of
  :mod:`eyegrasp.auth` (UNAUTHENTICATED / PERMISSION_DENIED before the handler
  runs), maps domain exceptions (:mod:`eyegrasp.errors`) to status codes, and logs
  one line per call with the caller's role and peer, all in one interceptor
  (:mod:`eyegrasp.interceptor`).
- :func:`main_for` is what ``python -m services.<name>`` runs: loads the cell
  config, builds the service, serves until SIGTERM/SIGINT, then stops gracefully
  (health NOT_SERVING, in-flight calls drained, backends closed) and exits 0.
- :func:`channel` makes client channels with the cell's TLS settings that send the
  cell's credential (operator by default) on every call.

Binding a non-loopback address without TLS is refused unless the config says
``[grpc] allow_plaintext_remote = true``.
"""

from __future__ import annotations

import argparse
import dataclasses
import faulthandler
import ipaddress
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any, TypeVar

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from eyegrasp import auth, channels
from eyegrasp.config import (
    CellConfig,
    GrpcConfig,
    SecurityConfig,
    ServiceConfig,
    TLSConfig,
    load_config,
    parse_options,
)
from eyegrasp.errors import ConfigError, EyegraspError
from eyegrasp.interceptor import Interceptor, calls_in_flight

log = logging.getLogger("eyegrasp.service")
T = TypeVar("T")

AddFn = Callable[[Any, grpc.Server], None]


@dataclass
class Bundle:
    """What a service's ``build(ctx)`` returns."""

    #: (add_XServicer_to_server, servicer) pairs.
    servicers: list[tuple[AddFn, Any]]
    #: Full names of the services, e.g. ``service_name(arm_pb2, "ArmService")``.
    service_names: list[str]
    #: Called in order at shutdown (after the server stopped).
    on_stop: list[Callable[[], None]] = field(default_factory=list)
    #: Roles of RPCs not in :data:`eyegrasp.auth.ACCESS` ("/pkg.Service/Method" ->
    #: "open" | "observer" | "operator"); an RPC in neither needs "operator".
    access: dict[str, str] = field(default_factory=dict)


def service_name(pb2_module: ModuleType, service: str) -> str:
    """Full name (``eyegrasp.v1.ArmService``) of a service of a generated module."""
    return str(pb2_module.DESCRIPTOR.services_by_name[service].full_name)


class Health:
    """gRPC health for one server: every registered service name and "" together."""

    def __init__(self) -> None:
        self.servicer = health.HealthServicer(experimental_non_blocking=True)
        self._names: list[str] = [""]
        self._serving = False
        self._lock = threading.Lock()
        self._publish()

    def add_names(self, names: Sequence[str]) -> None:
        with self._lock:
            self._names.extend(n for n in names if n not in self._names)
        self._publish()

    @property
    def serving(self) -> bool:
        return self._serving

    def set_serving(self, serving: bool) -> None:
        """SERVING when the backend is ready, NOT_SERVING when it is not. Published
        only on a change: a Watch stream sees each transition once (the probe sets
        the same status every period)."""
        with self._lock:
            changed = serving != self._serving
            self._serving = serving
        if changed:
            log.info("health -> %s", "SERVING" if serving else "NOT_SERVING")
            self._publish()

    def shutdown(self) -> None:
        with self._lock:
            self._serving = False
        self.servicer.enter_graceful_shutdown()

    def _publish(self) -> None:
        status = (
            health_pb2.HealthCheckResponse.SERVING
            if self._serving
            else health_pb2.HealthCheckResponse.NOT_SERVING
        )
        for n in list(self._names):
            self.servicer.set(n, status)


REFLECTION_V1 = "grpc.reflection.v1.ServerReflection"
_V1_FILE = "grpc/reflection/v1/reflection.proto"
_v1_lock = threading.Lock()


def _ensure_reflection_v1_descriptor() -> None:
    """Put ``grpc.reflection.v1`` into the default descriptor pool (so reflection can
    describe itself). grpcio-reflection 1.85 ships only v1alpha; v1 is the same proto
    under another package (wire-identical messages), so its descriptor is v1alpha's,
    renamed."""
    from google.protobuf import descriptor_pb2, descriptor_pool
    from grpc_reflection.v1alpha import reflection_pb2

    pool = descriptor_pool.Default()
    with _v1_lock:
        try:
            pool.FindFileByName(_V1_FILE)
            return
        except KeyError:
            pass
        fdp = descriptor_pb2.FileDescriptorProto()
        reflection_pb2.DESCRIPTOR.CopyToProto(fdp)
        old = fdp.package
        fdp.name, fdp.package = _V1_FILE, "grpc.reflection.v1"
        for msg in fdp.message_type:
            for fld in msg.field:
                if fld.type_name.startswith(f".{old}."):
                    fld.type_name = ".grpc.reflection.v1." + fld.type_name[len(old) + 2:]
        for svc in fdp.service:
            for m in svc.method:
                m.input_type = ".grpc.reflection.v1." + m.input_type.rsplit(".", 1)[1]
                m.output_type = ".grpc.reflection.v1." + m.output_type.rsplit(".", 1)[1]
        pool.Add(fdp)


class _ReflectionServicer(reflection.ReflectionServicer):
    """grpcio-reflection's servicer, plus method symbols: ``file_containing_symbol``
    of ``pkg.Service.Method`` (what ``grpcurl describe pkg.Service.Method`` asks)
    answers with the service's file instead of NOT_FOUND (the Python descriptor pool
    does not index methods)."""

    def _file_containing_symbol(self, request: Any, fully_qualified_name: str) -> Any:
        response = super()._file_containing_symbol(request, fully_qualified_name)
        if response.HasField("error_response") and "." in fully_qualified_name:
            parent, _, method = fully_qualified_name.rpartition(".")
            try:
                svc = self._pool.FindServiceByName(parent)
            except KeyError:
                return response
            if method in svc.methods_by_name:
                return super()._file_containing_symbol(request, parent)
        return response


def _enable_reflection(service_names: Sequence[str], server: grpc.Server) -> None:
    """Serve reflection as v1alpha and v1 (one servicer, wire-identical messages)."""
    from grpc_reflection.v1alpha import reflection_pb2

    _ensure_reflection_v1_descriptor()
    servicer = _ReflectionServicer([*service_names, REFLECTION_V1])
    method = grpc.stream_stream_rpc_method_handler(
        servicer.ServerReflectionInfo,
        request_deserializer=reflection_pb2.ServerReflectionRequest.FromString,
        response_serializer=reflection_pb2.ServerReflectionResponse.SerializeToString,
    )
    server.add_generic_rpc_handlers(tuple(
        grpc.method_handlers_generic_handler(name, {"ServerReflectionInfo": method})
        for name in (reflection.SERVICE_NAME, REFLECTION_V1)))


def is_loopback(host: str) -> bool:
    """True for localhost and loopback IPs (brackets of an IPv6 literal allowed)."""
    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _server_credentials(tls: TLSConfig) -> grpc.ServerCredentials:
    return grpc.ssl_server_credentials(
        [(channels.read_tls_file(tls.key_file), channels.read_tls_file(tls.cert_file))],
        root_certificates=channels.read_tls_file(tls.ca_file) if tls.ca_file else None,
        require_client_auth=tls.require_client_auth,
    )




def create_server(
    address: str,
    bundle: Bundle,
    *,
    health_reporter: Health | None = None,
    tls: TLSConfig | None = None,
    grpc_config: GrpcConfig | None = None,
    security: SecurityConfig | None = None,
    keyring: auth.Keyring | None = None,
) -> tuple[grpc.Server, int, Health]:
    """Build and start a server for ``bundle`` on ``address`` ("host:port", port 0 = any).

    Calls are checked against ``keyring`` (default: the default cell's, see
    :func:`eyegrasp.auth.secrets_dir`) when ``security.enforce``; otherwise the
    caller's role is only logged. Returns (server, bound port, health). Health is
    NOT_SERVING until the caller (or the backend) calls ``health.set_serving(True)``.
    """
    from concurrent import futures

    grpc_config = grpc_config or GrpcConfig()
    security = security or SecurityConfig()
    if keyring is None:
        try:
            keyring = auth.keyring_for(None)
        except ConfigError as e:
            if security.enforce:
                raise
            log.warning("credentials unavailable (%s); calls are not checked", e)
    host, _, port_s = address.rpartition(":")
    if not host or not port_s.isdigit():
        raise ConfigError(f"address must be HOST:PORT, got {address!r}")
    if tls is None and not is_loopback(host) and not grpc_config.allow_plaintext_remote:
        raise ConfigError(
            f"refusing to bind {address} without TLS: configure [tls] (server certificate), "
            "or set [grpc] allow_plaintext_remote = true to accept plaintext on a network"
        )
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=grpc_config.max_workers, thread_name_prefix="grpc"),
        interceptors=[Interceptor(keyring, enforce=security.enforce, access=bundle.access)],
        options=channels.message_options(grpc_config),
    )
    hr = health_reporter or Health()
    for add_fn, servicer in bundle.servicers:
        add_fn(servicer, server)
    health_pb2_grpc.add_HealthServicer_to_server(hr.servicer, server)
    hr.add_names(bundle.service_names)
    _enable_reflection([*bundle.service_names, health.SERVICE_NAME, reflection.SERVICE_NAME], server)
    if tls is None:
        port = server.add_insecure_port(address)
    else:
        port = server.add_secure_port(address, _server_credentials(tls))
    if port == 0:
        raise ConfigError(f"could not bind {address} (in use?)")
    server.start()
    return server, port, hr


def channel(address: str, cell: CellConfig | None = None, *, role: str | None = auth.OPERATOR,
            credentials: str | None = None) -> grpc.Channel:
    """:func:`eyegrasp.channels.channel` with the cell first (the servers' callers' order)."""
    return channels.channel(address, role, cell=cell, credentials=credentials)


def wait_for_serving(address: str, *, timeout: float = 10.0, cell: CellConfig | None = None,
                     service: str = "") -> bool:
    """Block until the health of ``address`` reports SERVING (Watch stream, no polling)."""
    deadline = time.monotonic() + timeout
    with channel(address, cell, role=None) as ch:  # health is open
        stub = health_pb2_grpc.HealthStub(ch)
        while time.monotonic() < deadline:
            try:
                for resp in stub.Watch(health_pb2.HealthCheckRequest(service=service),
                                       timeout=max(0.05, deadline - time.monotonic())):
                    if resp.status == health_pb2.HealthCheckResponse.SERVING:
                        return True
            except grpc.RpcError as e:
                if e.code() == grpc.StatusCode.DEADLINE_EXCEEDED:
                    return False
                # UNAVAILABLE while the server is not up yet: wait for the channel.
                try:
                    grpc.channel_ready_future(ch).result(timeout=max(0.05, deadline - time.monotonic()))
                except grpc.FutureTimeoutError:
                    return False
    return False


@dataclass
class ServiceContext:
    """What a service's ``build`` function gets."""

    name: str
    cell: CellConfig
    config: ServiceConfig
    health: Health
    _zenoh: Any = None
    _zenoh_lock: threading.Lock = field(default_factory=threading.Lock)
    _on_stop: list[Callable[[], None]] = field(default_factory=list)

    def options(self, cls: type[T]) -> T:
        """The ``[services.<name>.options]`` table parsed strictly into ``cls``."""
        where = f"{self.cell.path or 'config'}: [services.{self.name}.options]"
        return parse_options(cls, self.config.options, where=where)

    def address_of(self, service: str) -> str:
        return self.cell.address_of(service)

    def channel_to(self, service: str, role: str = auth.OPERATOR) -> grpc.Channel:
        """A channel to another service of the cell, sending this cell's ``role`` credential."""
        return channel(self.cell.address_of(service), self.cell, role=role)

    def zenoh(self) -> Any:
        """This process's Zenoh session (opened on first use, closed at shutdown)."""
        with self._zenoh_lock:
            if self._zenoh is None:
                from eyegrasp.zenoh_session import open_session

                self._zenoh = open_session(self.cell, self.name)
            return self._zenoh

    def close(self) -> None:
        for fn in self._on_stop:
            try:
                fn()
            except Exception:
                log.exception("error during shutdown")
        if self._zenoh is not None:
            self._zenoh.close()
            self._zenoh = None


def make_context(name: str, cell: CellConfig, **overrides: Any) -> ServiceContext:
    """A context for service ``name`` of ``cell`` (overrides: address, backend, options)."""
    svc = cell.service(name)
    if overrides:
        svc = dataclasses.replace(svc, **overrides)
    return ServiceContext(name=name, cell=cell, config=svc, health=Health())


def serve(ctx: ServiceContext, build: Callable[[ServiceContext], Bundle]) -> tuple[grpc.Server, int, Bundle]:
    """Build the service of ``ctx`` and start its server; returns (server, port, bundle)."""
    bundle = build(ctx)
    try:
        keyring: auth.Keyring | None = auth.keyring_for(ctx.cell)
    except ConfigError as e:
        if ctx.cell.security.enforce:
            raise
        log.warning("credentials unavailable (%s); calls are not checked", e)
        keyring = None
    server, port, _ = create_server(
        ctx.config.address, bundle, health_reporter=ctx.health, tls=ctx.cell.tls,
        grpc_config=ctx.cell.grpc, security=ctx.cell.security, keyring=keyring,
    )
    ctx._on_stop[:0] = bundle.on_stop
    return server, port, bundle


def main_for(name: str, build: Callable[[ServiceContext], Bundle], argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m services.<name>``; returns the exit code."""
    parser = argparse.ArgumentParser(prog=f"python -m services.{name}",
                                     description=f"eyegrasp {name} service")
    parser.add_argument("--config", help="cell config TOML (default: $EYEGRASP_CONFIG or configs/sim_cell.toml)")
    parser.add_argument("--address", help="override HOST:PORT (port 0 = any free port)")
    parser.add_argument("--backend", help="override the backend")
    parser.add_argument("--log-level", default="INFO")
    parser.add_argument("--threads", type=int, default=1, help="numpy/torch threads (default 1)")
    parser.add_argument("--grace", type=float, default=3.0, help="seconds to drain calls on SIGTERM")
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=args.log_level.upper(), stream=sys.stderr,
        format=f"%(asctime)s {name} %(levelname)s %(name)s: %(message)s",
    )
    # SIGUSR1 prints every thread's stack to stderr: a process that does not stop can
    # say where it is (tests send it before they kill one)
    if hasattr(signal, "SIGUSR1"):
        faulthandler.register(signal.SIGUSR1, all_threads=True)
    from eyegrasp.runtime import limit_threads

    limit_threads(args.threads)
    try:
        cell = load_config(args.config)
        # One process, one cell: clients made without the cell (backends' own channels)
        # find this cell's credentials too.
        os.environ.setdefault(auth.ENV_DIR, str(auth.secrets_dir(cell)))
        overrides = {k: v for k, v in (("address", args.address), ("backend", args.backend)) if v}
        ctx = make_context(name, cell, **overrides)
        server, port, _ = serve(ctx, build)
    except EyegraspError as e:
        log.error("cannot start %s: %s", name, e)
        return 2
    host = ctx.config.address.rpartition(":")[0]
    # One parseable line on stdout: tests and supervisors that bound port 0 read it.
    print(f"eyegrasp {name} listening on {host}:{port} backend={ctx.config.backend}", flush=True)
    log.info("serving %s on %s:%d (backend %s)", name, host, port, ctx.config.backend)

    stopping = threading.Event()
    stopped = threading.Event()

    def stop_server() -> None:
        # In-flight calls get `grace` seconds, then they are cancelled; a handler that
        # ignores its cancellation must not hold the shutdown (wait_for_termination
        # would wait for it), so the stop is bounded.
        server.stop(args.grace).wait(args.grace + 2.0)
        stopped.set()

    def on_signal(signum: int, _frame: Any) -> None:
        if stopping.is_set():
            return
        stopping.set()
        log.info("received %s, stopping", signal.Signals(signum).name)
        ctx.health.shutdown()
        threading.Thread(target=stop_server, name="stop", daemon=True).start()

    def watch_termination() -> None:
        server.wait_for_termination()
        stopped.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    threading.Thread(target=watch_termination, name="termination", daemon=True).start()
    stopped.wait()
    ctx.close()
    running = calls_in_flight()
    log.info("stopped")
    if running:
        # A handler still computing after the grace period (its call is already
        # cancelled) must not keep the process alive: the executor's threads are
        # joined at interpreter exit. Everything is closed; leave now.
        log.warning("exiting with %d handler thread(s) still running", running)
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
    return 0
