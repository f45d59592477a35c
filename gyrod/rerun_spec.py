"""The ``--rerun`` value, parsed without importing rerun (the config is checked before any
sink opens, and on an install without the viewer extra).

One syntax for every sink, ``KIND:TARGET`` as ``--out csv:PATH``:

* ``off``, ``spawn``;
* ``connect`` or ``connect:URL`` / ``connect:HOST:PORT`` (a viewer that is already running);
* ``save:FILE.rrd``;
* ``serve`` or ``serve:PORT``: a gRPC server plus the web viewer on PORT (default 9090), gRPC
  on PORT + 1 (default 9876), bound to ``rerun_bind`` (default ``127.0.0.1``: nothing is
  opened beyond loopback; binding every interface takes ``--rerun-bind 0.0.0.0``, said so).

The older ``KIND=TARGET`` spelling (``save=FILE``) still parses; :attr:`RerunSpec.notice`
then carries the one-line notice the sink logs.
"""

from __future__ import annotations

from dataclasses import dataclass
from urllib.parse import urlparse

from gyrod.errors import ConfigError

MODES = ("off", "spawn", "connect", "save", "serve")
DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090
#: the only bind addresses that open nothing beyond this machine
LOOPBACK_BINDS = ("127.0.0.1", "::1", "localhost")
FORMS = "off, spawn, connect[:URL], save:FILE.rrd or serve[:PORT]"


@dataclass(frozen=True, slots=True)
class RerunSpec:
    """A parsed ``--rerun`` value: ``mode`` and its argument (URL, file or ports);
    ``notice``: what to tell the user about the spelling ("" when there is nothing)."""

    mode: str
    url: str = DEFAULT_CONNECT_URL
    path: str = ""
    web_port: int = DEFAULT_WEB_PORT
    grpc_port: int = DEFAULT_GRPC_PORT
    notice: str = ""


def host_port(url: str) -> tuple[str, int]:
    """(host, port) of a viewer URL; ConfigError naming the URL otherwise."""
    u = urlparse(url)
    if not u.hostname:
        raise ConfigError(f"rerun connect URL has no host: {url!r}")
    try:
        port = u.port or DEFAULT_GRPC_PORT
    except ValueError:
        raise ConfigError(f"rerun connect URL has a bad port: {url!r}") from None
    return u.hostname, port


def _split(spec: str) -> tuple[str, str, str]:
    """(mode, target, notice): ``KIND:TARGET``, or the older ``KIND=TARGET`` with a notice."""
    colon, equals = spec.find(":"), spec.find("=")
    if equals >= 0 and (colon < 0 or equals < colon):
        mode, _, arg = spec.partition("=")
        return mode, arg, f"--rerun {spec}: the {mode}= spelling is old; write --rerun {mode}:{arg}"
    mode, _, arg = spec.partition(":")
    return mode, arg, ""


def parse_spec(spec: str) -> RerunSpec:
    """The :class:`RerunSpec` of a ``--rerun`` value (forms in the module docstring);
    ConfigError naming the value and the forms otherwise."""
    mode, arg, notice = _split(spec.strip())
    if mode in ("off", "spawn"):
        if arg:
            raise ConfigError(f"rerun {mode} takes no target, got {spec!r}")
        return RerunSpec(mode, notice=notice)
    if mode == "connect":
        url = arg or DEFAULT_CONNECT_URL
        if "://" not in url:  # host:port shorthand
            url = f"rerun+http://{url}/proxy"
        host_port(url)
        return RerunSpec("connect", url=url, notice=notice)
    if mode == "save":
        if not arg:
            raise ConfigError("rerun save needs a file: --rerun save:FILE.rrd")
        return RerunSpec("save", path=arg, notice=notice)
    if mode == "serve":
        if not arg:
            return RerunSpec("serve", notice=notice)
        try:
            port = int(arg)
        except ValueError:
            raise ConfigError(f"rerun serve:PORT needs a port number, got {arg!r}") from None
        if not 1 <= port <= 65534:
            raise ConfigError(f"rerun serve port must be 1..65534, got {port}")
        return RerunSpec("serve", web_port=port, grpc_port=port + 1, notice=notice)
    raise ConfigError(f"rerun must be {FORMS}, got {spec!r}")
