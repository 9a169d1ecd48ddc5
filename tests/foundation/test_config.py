"""The cell configuration loader: strict keys and types, clear messages."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest

from eyegrasp.config import (
    ROOT,
    SERVICE_NAMES,
    ConfigError,
    config_from_dict,
    load_config,
    parse_options,
    with_service,
)


@pytest.mark.parametrize("name", ["sim_cell.toml", "fake_cell.toml"])
def test_shipped_configs_load(name: str) -> None:
    cfg = load_config(ROOT / "configs" / name)
    assert set(cfg.services) == set(SERVICE_NAMES)
    assert all(s.address.startswith("127.0.0.1:") for s in cfg.services.values())
    ports = [s.address for s in cfg.services.values()]
    assert len(set(ports)) == len(ports)
    assert cfg.tls is None and not cfg.grpc.allow_plaintext_remote


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"cel": {}}, "unknown top-level table(s) ['cel']"),
        ({"cell": {"nam": "x"}}, "[cell] unknown key(s) ['nam']"),
        ({"cell": {"name": "a/b"}}, "cell.name must be non-empty"),
        ({"services": {"armm": {}}}, "unknown service [services.armm]"),
        ({"services": {"arm": {"adress": "x"}}}, "[services.arm] unknown key(s) ['adress']"),
        ({"services": {"arm": {"address": "localhost"}}}, "must be HOST:PORT"),
        ({"services": {"arm": {"address": 50071}}}, "services.arm.address: must be a string"),
        ({"services": {"arm": {"enabled": "yes"}}}, "services.arm.enabled: must be true or false"),
        ({"grpc": {"max_workers": 1.5}}, "[grpc].max_workers: must be an integer"),
        ({"zenoh": {"mode": "router"}}, "zenoh.mode must be 'peer' or 'client'"),
        ({"zenoh": {"endpoints": {"a": 1}}}, "[zenoh].endpoints.a: must be a string"),
        ({"tls": {"cert_file": "c"}}, "[tls] needs cert_file and key_file"),
        ({"tls": {"cert_file": "c", "key_file": "k", "require_client_auth": True}}, "needs ca_file"),
    ],
)
def test_rejects_unknown_keys_and_bad_types(data: dict, message: str) -> None:  # type: ignore[type-arg]
    with pytest.raises(ConfigError) as e:
        config_from_dict(data, path="cell.toml")
    assert message in str(e.value)
    assert str(e.value).startswith("cell.toml")


def test_load_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[cell\nname=")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_env_var_selects_the_config(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    p = tmp_path / "c.toml"
    p.write_text('[cell]\nname = "lab-2"\n[services.arm]\naddress = "127.0.0.1:1"\nbackend = "ur"\n')
    monkeypatch.setenv("EYEGRASP_CONFIG", str(p))
    cfg = load_config()
    assert cfg.name == "lab-2" and cfg.address_of("arm") == "127.0.0.1:1"
    with pytest.raises(ConfigError, match="service 'gripper' is not configured"):
        cfg.service("gripper")
    cfg2 = with_service(cfg, "arm", backend="fake")
    assert cfg2.service("arm").backend == "fake" and cfg.service("arm").backend == "ur"


@dataclass
class Sub:
    k: int = 1


@dataclass
class Options:
    speed: float = 1.0
    name: str = "x"
    joints: list[float] = field(default_factory=list)
    flag: bool = False
    nested: Sub = field(default_factory=Sub)
    maybe: float | None = None


def test_parse_options_is_strict() -> None:
    o = parse_options(Options, {"speed": 2, "joints": [0, 1.5], "nested": {"k": 3}, "maybe": 1})
    assert o == Options(speed=2.0, joints=[0.0, 1.5], nested=Sub(k=3), maybe=1.0)
    assert isinstance(o.speed, float)
    for table, msg in [
        ({"sped": 1}, "unknown key(s) ['sped']"),
        ({"speed": "fast"}, "opts.speed: must be a number"),
        ({"speed": True}, "opts.speed: must be a number"),
        ({"joints": [1, "a"]}, "opts.joints[1]: must be a number"),
        ({"flag": 1}, "opts.flag: must be true or false"),
        ({"nested": {"j": 1}}, "opts.nested: unknown key(s) ['j']"),
    ]:
        with pytest.raises(ConfigError) as e:
            parse_options(Options, table, where="opts")
        assert msg in str(e.value)
