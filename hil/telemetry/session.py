"""The zenoh session configuration: built from `ZenohConfig` alone, loopback-confined by default.

`zenoh_config` is the one place that turns the ``[telemetry]`` section into a zenoh
configuration; the service and every tool (``hil telemetry``, ``hil record``, ``hil command``)
use it. zenoh's own defaults would listen on every interface (``tcp/[::]:0``) and scout by
multicast; here:

- multicast scouting and gossip are always off: a session only talks to the endpoints it is
  given (``listen``) and the ones it dials (``connect``);
- ``mode = "peer"`` listens on exactly the configured endpoints (the daemon's default is
  ``tcp/127.0.0.1:7447``; a tool's is none at all);
- ``mode = "client"`` listens on nothing and needs a router (or a peer) in ``connect``.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from typing import Any

import zenoh

from hil.telemetry.errors import TelemetryError
from hil.telemetry.keys import DEFAULT_ENDPOINT
from hil.telemetry.settings import ZenohConfig

#: Reconnection back-off for ``connect`` endpoints that are not up yet [ms].
_RETRY = {"period_init_ms": 250, "period_max_ms": 2000, "period_increase_factor": 2.0}

_ENDPOINT = re.compile(r"^[a-z][a-z0-9-]*/\S+$")


def zcall(fn: Any) -> None:
    """Call a zenoh method the stubs leave untyped (``close``, ``undeclare``, ``drop``)."""
    fn()


def check_endpoint(endpoint: str, what: str = "endpoint") -> str:
    """Return `endpoint` if it looks like a zenoh locator (``proto/address``), else raise."""
    if not _ENDPOINT.match(endpoint):
        raise TelemetryError(
            f"{what} {endpoint!r} is not a zenoh endpoint (e.g. {DEFAULT_ENDPOINT})"
        )
    return endpoint


def config_dict(cfg: ZenohConfig) -> dict[str, Any]:
    """The zenoh configuration of `cfg` as a plain dict (what `zenoh_config` loads).

    Parameters
    ----------
    cfg
        The ``[telemetry]`` section. Only ``mode``, ``listen`` and ``connect`` matter here.
    """
    listen = list(cfg.listen) if cfg.mode == "peer" else []
    return {
        "mode": cfg.mode,
        "listen": {"endpoints": listen},
        "connect": {"endpoints": list(cfg.connect), "retry": dict(_RETRY)},
        "scouting": {
            "multicast": {"enabled": False},
            "gossip": {"enabled": False},
        },
    }


def zenoh_config(cfg: ZenohConfig) -> zenoh.Config:
    """The zenoh `Config` of `cfg`: no multicast scouting, no gossip, explicit endpoints only."""
    for name in ("listen", "connect"):
        for ep in getattr(cfg, name):
            check_endpoint(ep, f"telemetry.{name}")
    if cfg.mode == "client" and not cfg.connect:
        raise TelemetryError("telemetry.connect: client mode needs at least one endpoint")
    return zenoh.Config.from_json5(json.dumps(config_dict(cfg)))


def tool_settings(
    connect: Sequence[str] = (DEFAULT_ENDPOINT,),
    mode: str = "peer",
    listen: Sequence[str] = (),
    platform_id: str = "platform1",
) -> ZenohConfig:
    """The `ZenohConfig` of a tool that dials a daemon (or a router) and listens on nothing.

    Parameters
    ----------
    connect
        Endpoints to dial (the daemon's ``listen`` endpoint, or a router's).
    mode
        ``peer`` or ``client``.
    listen
        Endpoints the tool itself listens on (none by default).
    platform_id
        Which platform the tool is about.
    """
    if mode not in ("peer", "client"):
        raise TelemetryError(f"mode must be peer or client, got {mode!r}")
    for ep in (*connect, *listen):
        check_endpoint(ep)
    return ZenohConfig(
        platform_id=platform_id,
        mode="peer" if mode == "peer" else "client",
        listen=tuple(listen),
        connect=tuple(connect),
    )


def _one_line(exc: BaseException) -> str:
    """zenoh's error text without the Rust source locations (`` at /path/file.rs:12``)."""
    text = re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(exc))
    return " ".join(text.split()).rstrip(".")


def open_session(cfg: ZenohConfig) -> zenoh.Session:
    """Open a zenoh session for `cfg`.

    Raises
    ------
    TelemetryError
        One line saying why (e.g. the listen port is taken, no router answers in client mode).
    """
    conf = zenoh_config(cfg)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        where = ", ".join(cfg.listen if cfg.mode == "peer" else cfg.connect) or "no endpoint"
        raise TelemetryError(
            f"cannot open zenoh session ({cfg.mode}, {where}): {_one_line(exc)}"
        ) from None
