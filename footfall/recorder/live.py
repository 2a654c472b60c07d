"""The live view: the log's channels served over the Foxglove WebSocket protocol, from the writer process.

:class:`LiveView` runs foxglove-sdk's WebSocket server (``foxglove.start_server``: the
``foxglove.websocket.v1`` protocol, its own threads) in the recorder's writer process, and
hands it each message as the very bytes written to the file (same topics, schemas and
encodings). The control tick never sees it: a slow or stuck client only fills that client's
queue in the server (``message_backlog_size``, the oldest dropped). Bound to 127.0.0.1 unless
a host is given. Open it in Foxglove: "Open connection", ``ws://HOST:PORT``.
"""
from __future__ import annotations

DEFAULT_HOST = "127.0.0.1"
BACKLOG = 4096  # messages queued per client before the oldest are dropped


def parse_address(spec: str) -> tuple[str, int]:
    """``"[HOST:]PORT"`` -> (host, port); ValueError with a one-line reason when it is not one."""
    host, sep, port = str(spec).rpartition(":")
    if not sep:
        host = DEFAULT_HOST
    host = host.strip("[]") or DEFAULT_HOST
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"--live {spec!r}: expected [HOST:]PORT, e.g. 8765 or 0.0.0.0:8765") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"--live {spec!r}: the port must be 0..65535")
    return host, p


class LiveView:
    """A Foxglove WebSocket server fed with encoded messages (``channel`` once, then ``log``)."""

    def __init__(self, spec: str):
        import foxglove
        host, port = parse_address(spec)
        self._fg = foxglove
        self._ctx = foxglove.Context()  # its own: nothing else logs into it (no MCAP sink of the sdk's)
        self._server = foxglove.start_server(name="footfall", host=host, port=port, context=self._ctx,
                                             message_backlog_size=BACKLOG)
        self.address = f"{host}:{self._server.port}"
        self._channels: dict[int, object] = {}

    def channel(self, cid: int, topic: str, schema: str, message_encoding: str, schema_encoding: str,
                schema_data: bytes) -> None:
        fg = self._fg
        self._channels[cid] = fg.Channel(topic, schema=fg.Schema(name=schema, encoding=schema_encoding,
                                                                 data=schema_data),
                                         message_encoding=message_encoding, context=self._ctx)

    def log(self, cid: int, data: bytes, log_time_ns: int) -> None:
        self._channels[cid].log(data, log_time=log_time_ns)

    def close(self) -> None:
        self._server.stop()
