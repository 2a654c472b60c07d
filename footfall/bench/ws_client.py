"""A minimal Foxglove WebSocket client (``foxglove.websocket.v1``) on the standard library alone.

Written from the published protocol (github.com/foxglove/ws-protocol, docs/spec.md), not from
the server's code: an RFC 6455 handshake asking for the ``foxglove.websocket.v1``
subprotocol (and ``foxglove.sdk.v1``, foxglove-sdk's name for it), the server's JSON
``serverInfo`` and ``advertise`` text frames, a ``subscribe`` request, and binary "Message
Data" frames (opcode 0x01, uint32 subscription id, uint64 log time ns, the message). Used by
the live-view test and by ``footfall bench log --live`` (``python -m footfall.bench.ws_client
ws://HOST:PORT``: subscribe to everything while stdin says "sub", count the messages, until
stdin closes).
"""
from __future__ import annotations

import base64
import json
import os
import socket
import struct
import sys
import time

# what we offer, as the Foxglove app does: the published v1 protocol, and foxglove-sdk's name for it
SUBPROTOCOL = "foxglove.websocket.v1, foxglove.sdk.v1"


class WsClient:
    def __init__(self, url: str, timeout: float = 10.0):
        hostport = url.split("://", 1)[-1].rstrip("/")
        host, _, port = hostport.rpartition(":")
        self.sock = socket.create_connection((host, int(port)), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: {hostport}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                           f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                           f"Sec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            b = self.sock.recv(4096)
            if not b:
                raise ConnectionError("closed during the handshake")
            head += b
        head, _, rest = head.partition(b"\r\n\r\n")
        self.buf, self.pos = bytearray(rest), 0
        status = head.split(b"\r\n", 1)[0]
        if b" 101 " not in status + b" ":
            raise ConnectionError(f"handshake refused: {status.decode(errors='replace')}")
        self.channels: dict[int, dict] = {}  # advertised, by channel id
        self.subs: dict[int, int] = {}  # subscription id -> channel id

    def _read(self, n: int) -> bytes:
        while len(self.buf) - self.pos < n:
            if self.pos:  # drop what was read (once per receive, not per frame)
                del self.buf[:self.pos]
                self.pos = 0
            b = self.sock.recv(1 << 18)
            if not b:
                raise ConnectionError("connection closed")
            self.buf += b
        out = bytes(self.buf[self.pos:self.pos + n])
        self.pos += n
        return out

    def frame(self) -> tuple[int, bytes]:
        """The next complete message: (opcode, payload); pings answered, fragments joined."""
        data, first_op = b"", None
        while True:
            b0, b1 = self._read(2)
            op, fin, n = b0 & 0x0F, b0 & 0x80, b1 & 0x7F
            if n == 126:
                (n,) = struct.unpack(">H", self._read(2))
            elif n == 127:
                (n,) = struct.unpack(">Q", self._read(8))
            mask = self._read(4) if b1 & 0x80 else None
            payload = self._read(n)
            if mask:
                payload = bytes(c ^ mask[i % 4] for i, c in enumerate(payload))
            if op == 9:  # ping
                self._send(10, payload)
                continue
            if op >= 8:
                if op == 8:
                    raise ConnectionError("closed by the server")
                continue
            first_op = op if first_op is None else first_op
            data += payload
            if fin:
                return first_op, data

    def _send(self, op: int, payload: bytes) -> None:
        mask = os.urandom(4)
        n = len(payload)
        head = bytes([0x80 | op]) + (bytes([0x80 | n]) if n < 126 else
                                     bytes([0x80 | 126]) + struct.pack(">H", n) if n < 65536 else
                                     bytes([0x80 | 127]) + struct.pack(">Q", n))
        self.sock.sendall(head + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(payload)))

    def send_json(self, obj) -> None:
        self._send(1, json.dumps(obj).encode())

    def subscribe(self, topics=None) -> None:
        """Subscribe to the advertised channels on ``topics`` (None: all)."""
        subs = []
        for cid, ch in self.channels.items():
            if (topics is None or ch["topic"] in topics) and cid not in self.subs.values():
                sid = len(self.subs) + 1
                self.subs[sid] = cid
                subs.append({"id": sid, "channelId": cid})
        if subs:
            self.send_json({"op": "subscribe", "subscriptions": subs})

    def _resubscribe(self, status: str) -> None:
        """foxglove-sdk 0.30 may answer a subscription sent right after a channel's advertisement
        with "Unknown channel ID: N" (its own race); ask again, the channel is known by then."""
        import re
        m = re.search(r"[Uu]nknown channel ID: (\d+)", status)
        if m is None:
            return
        cid = int(m.group(1))
        for sid, c in list(self.subs.items()):
            if c == cid and cid in self.channels:
                time.sleep(0.01)
                self.send_json({"op": "subscribe", "subscriptions": [{"id": sid, "channelId": cid}]})

    def unsubscribe(self) -> None:
        if self.subs:
            self.send_json({"op": "unsubscribe", "subscriptionIds": list(self.subs)})
            self.subs = {}

    def next(self):
        """The next event: ("json", dict) for a text frame (``advertise`` recorded), or
        ("message", channel dict, log_time_ns, payload bytes) for a Message Data frame."""
        op, data = self.frame()
        if op == 1:
            m = json.loads(data)
            if m.get("op") == "advertise":
                for ch in m["channels"]:
                    self.channels[ch["id"]] = ch
            elif m.get("op") == "unadvertise":
                for cid in m["channelIds"]:
                    self.channels.pop(cid, None)
            elif m.get("op") == "status":
                self._resubscribe(m.get("message", ""))
            return ("json", m)
        if data[:1] == b"\x01":
            sid, t = struct.unpack_from("<IQ", data, 1)
            return ("message", self.channels.get(self.subs.get(sid)), t, data[13:])
        return ("binary", data)

    def close(self) -> None:
        try:
            self._send(8, b"")
        except OSError:
            pass
        self.sock.close()


def main(argv) -> int:
    """Read every advertised channel while stdin says so: a line "sub" subscribes to all, "unsub"
    unsubscribes; at the end of stdin print the message count and stop."""
    import threading
    c = WsClient(argv[0])
    c.sock.settimeout(None)
    want = threading.Event()

    def control():
        for line in sys.stdin:
            if line.strip() == "sub":
                want.set()
                c.subscribe()
            elif line.strip() == "unsub":
                want.clear()
                c.unsubscribe()
        try:
            c.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
    threading.Thread(target=control, daemon=True).start()
    n = 0
    while True:
        try:
            ev = c.next()
        except (ConnectionError, OSError):
            break
        if ev[0] == "json" and want.is_set():
            c.subscribe()
        elif ev[0] == "message":
            n += 1
    print(json.dumps({"messages": n}), flush=True)
    c.sock.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
