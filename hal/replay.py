"""A HAL backend that plays a recorded MCAP log back: ``_read()`` returns the recorded frames.

The log is the one ``footfall.recorder.Recorder`` writes: ``/hal/frame`` (``footfall.SensorFrame``
JSON with float64 repr, so the frames come back bit-exact), ``/hal/scan`` and ``/hal/faults``
(re-attached to the frame whose stamp they carry). ``_write`` hands nothing to any device; it
keeps the commands so that a replay can be compared with the recorded ``/control/command``.

This module also holds the tolerant log reader the runtime tools share (``iter_messages``):
it reads a file sequentially, validates chunk CRCs and, on a file cut short (a run killed
with SIGKILL), stops at the last complete chunk and says so. It sits in the HAL layer so that
the replay backend does not import the runtime; ``footfall.loginfo`` and the plots use it.
"""
from __future__ import annotations

import json
import math
import struct
import time
import zlib
from dataclasses import dataclass, field

import numpy as np

from .interface import HalError, JointLimits, RobotInterface
from .types import ImuSample, JointCommand, JointStates, LidarScan, LoadCellSample, SensorFrame

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_DATA_END = 0x0F

FRAME_TOPIC = "/hal/frame"
SCAN_TOPIC = "/hal/scan"
FAULT_TOPIC = "/hal/faults"
COMMAND_TOPIC = "/control/command"


class LogError(ValueError):
    """A log that cannot be read: not MCAP, corrupt, or cut before its first complete chunk."""


class ReplayEnded(HalError):
    """The replay has handed out its last frame."""


_SPECIAL = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


def num_array(values, dtype=np.float64) -> np.ndarray:
    """A JSON number list (non-finite values written as strings) back to a numpy array."""
    try:
        return np.array(values, dtype=dtype)
    except (ValueError, TypeError):
        return np.array([_SPECIAL.get(v, v) if isinstance(v, str) else v for v in values], dtype=dtype)


def num(v) -> float:
    return _SPECIAL[v] if isinstance(v, str) else float(v)


# --------------------------------------------------------------------------- reading
@dataclass
class ChannelInfo:
    id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema: bytes = b""


@dataclass
class ReadStatus:
    """What a sequential read found: complete file or where it stopped."""

    complete: bool = False
    truncated: bool = False
    note: str = ""
    chunks: int = 0
    bytes_read: int = 0
    size: int = 0
    library: str = ""
    profile: str = ""
    metadata: dict = field(default_factory=dict)


def _u16(b, o):
    return struct.unpack_from("<H", b, o)[0]


def _u32(b, o):
    return struct.unpack_from("<I", b, o)[0]


def _u64(b, o):
    return struct.unpack_from("<Q", b, o)[0]


def _str(b, o):
    n = _u32(b, o)
    return b[o + 4:o + 4 + n].decode(), o + 4 + n


def _bytes(b, o):
    n = _u32(b, o)
    return bytes(b[o + 4:o + 4 + n]), o + 4 + n


def _strmap(b, o):
    n = _u32(b, o)
    end = o + 4 + n
    o += 4
    d = {}
    while o < end:
        k, o = _str(b, o)
        v, o = _str(b, o)
        d[k] = v
    return d, end


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame
        return lz4.frame.decompress(data)
    raise LogError(f"unsupported chunk compression {compression!r}")


def iter_messages(path, topics=None, status: ReadStatus | None = None):
    """Yield ``(channel: ChannelInfo, log_time_ns, data: bytes)`` for every message, in file order.

    ``topics``: only these topics (others are skipped without decoding). ``status`` (a
    ReadStatus) is filled in as the read goes: on a file cut short it ends with
    ``truncated=True`` after the last complete chunk. Raises LogError for a file that is not
    MCAP, that is corrupt (bad CRC, undecodable chunk, impossible record) or that holds no
    complete chunk.
    """
    st = status if status is not None else ReadStatus()
    want = None if topics is None else set(topics)
    path = str(path)
    try:
        f = open(path, "rb")
    except OSError as e:
        raise LogError(f"{path}: cannot open: {e.strerror}") from None
    with f:
        f.seek(0, 2)
        st.size = size = f.tell()
        f.seek(0)
        magic = f.read(8)
        if magic != MAGIC:
            if len(magic) < 8 and MAGIC.startswith(magic) and magic:
                raise LogError(f"{path}: truncated MCAP file ({size} bytes, not even a header)")
            raise LogError(f"{path}: not an MCAP file (it does not start with the MCAP magic bytes)")
        schemas: dict[int, tuple] = {}
        channels: dict[int, ChannelInfo] = {}
        pos = 8
        n_chunks = 0

        def cut(what):
            st.truncated = True
            st.bytes_read = pos
            st.note = (f"file is truncated: {what} at byte {pos} of {size}; read {n_chunks} complete "
                       f"chunk(s), the rest is lost")

        def chan(b, o):
            cid = _u16(b, o)
            sid = _u16(b, o + 2)
            topic, o2 = _str(b, o + 4)
            enc, o2 = _str(b, o2)
            sname, senc, sdata = schemas.get(sid, ("", "", b""))
            return ChannelInfo(cid, topic, enc, sname, senc, sdata)

        def handle(op, body):
            """Schema/channel records anywhere; messages yielded by the caller."""
            if op == OP_SCHEMA:
                sid = _u16(body, 0)
                name, o = _str(body, 2)
                enc, o = _str(body, o)
                data, o = _bytes(body, o)
                schemas[sid] = (name, enc, data)
            elif op == OP_CHANNEL:
                c = chan(body, 0)
                channels[c.id] = c

        while True:
            head = f.read(9)
            if len(head) == 0:
                cut("no footer")
                break
            if len(head) < 9:
                cut("incomplete record header")
                break
            op = head[0]
            (length,) = struct.unpack_from("<Q", head, 1)
            if length > size - pos - 9:
                cut(f"incomplete record (opcode 0x{op:02x}, {length} bytes)")
                break
            body = f.read(length)
            if op == OP_CHUNK:
                try:
                    # start, end, uncompressed size, crc, compression, records
                    usize = _u64(body, 16)
                    crc = _u32(body, 24)
                    comp, o = _str(body, 28)
                    rlen = _u64(body, o)
                    data = body[o + 8:o + 8 + rlen]
                    if len(data) != rlen:
                        raise ValueError("chunk records length exceeds the chunk")
                    raw = _decompress(comp, data, usize)
                except LogError:
                    raise
                except Exception as e:
                    raise LogError(f"{path}: corrupt chunk at byte {pos}: {e}") from None
                if crc and zlib.crc32(raw) != crc:
                    raise LogError(f"{path}: corrupt chunk at byte {pos}: CRC mismatch")
                try:
                    o, end = 0, len(raw)
                    while o < end:
                        rop = raw[o]
                        (rl,) = struct.unpack_from("<Q", raw, o + 1)
                        rb = o + 9
                        if rb + rl > end:
                            raise ValueError("record runs past the end of its chunk")
                        if rop == OP_MESSAGE:
                            cid = _u16(raw, rb)
                            c = channels.get(cid)
                            if c is None:
                                raise ValueError(f"message on unknown channel {cid}")
                            if want is None or c.topic in want:
                                yield c, _u64(raw, rb + 6), raw[rb + 22:rb + rl]
                        else:
                            handle(rop, raw[rb:rb + rl])
                        o = rb + rl
                except (ValueError, struct.error, UnicodeDecodeError) as e:
                    raise LogError(f"{path}: corrupt chunk at byte {pos}: {e}") from None
                n_chunks += 1
                st.chunks = n_chunks
            elif op == OP_MESSAGE:
                cid = _u16(body, 0)
                c = channels.get(cid)
                if c is not None and (want is None or c.topic in want):
                    yield c, _u64(body, 6), body[22:]
            elif op in (OP_SCHEMA, OP_CHANNEL):
                try:
                    handle(op, body)
                except (struct.error, UnicodeDecodeError) as e:
                    raise LogError(f"{path}: corrupt record at byte {pos}: {e}") from None
            elif op == OP_HEADER:
                try:
                    st.profile, o = _str(body, 0)
                    st.library, o = _str(body, o)
                except (struct.error, UnicodeDecodeError):
                    raise LogError(f"{path}: corrupt header") from None
            elif op == 0x0C:  # metadata
                try:
                    name, o = _str(body, 0)
                    st.metadata[name], _ = _strmap(body, o)
                except (struct.error, UnicodeDecodeError):
                    raise LogError(f"{path}: corrupt metadata record at byte {pos}") from None
            elif op == OP_FOOTER:
                pos += 9 + length
                tail = f.read(8)
                if tail != MAGIC:
                    cut("footer without the closing magic")
                    break
                st.complete = True
                st.bytes_read = pos + 8
                break
            elif op == 0x00 or 0x0F < op < 0x80:
                raise LogError(f"{path}: corrupt record at byte {pos}: unknown opcode 0x{op:02x}")
            pos += 9 + length
            st.bytes_read = pos
        if n_chunks == 0 and not st.complete:
            raise LogError(f"{path}: {st.note or 'no data'}; no complete chunk to read")


# --------------------------------------------------------------------------- frame codec
def frame_from_json(m: dict) -> SensorFrame:
    j, imu, lc = m["joints"], m["imu"], m["load_cells"]
    return SensorFrame(
        stamp_ns=int(m["stamp_ns"]),
        joints=JointStates(q=num_array(j["q"]), dq=num_array(j["dq"]), tau=num_array(j["tau"]),
                           temperature=num_array(j["temperature"]),
                           fault=np.array(j["fault"], dtype=np.int32), stamp_ns=int(j["stamp_ns"])),
        imu=ImuSample(orientation=num_array(imu["orientation"]),
                      angular_velocity=num_array(imu["angular_velocity"]),
                      linear_acceleration=num_array(imu["linear_acceleration"]), stamp_ns=int(imu["stamp_ns"])),
        load_cells=LoadCellSample(values=num_array(lc["values"]), kind=lc["kind"], stamp_ns=int(lc["stamp_ns"])),
    )


def scan_from_json(m: dict) -> LidarScan:
    return LidarScan(angles=num_array(m["angles"]), ranges=num_array(m["ranges"]),
                     sensor_position=num_array(m["sensor_position"]),
                     sensor_orientation=num_array(m["sensor_orientation"]),
                     range_max=num(m["range_max"]), stamp_ns=int(m["stamp_ns"]))


def command_from_json(m: dict) -> JointCommand:
    from .types import CommandMode
    return JointCommand(q_des=num_array(m["q_des"]), dq_des=num_array(m["dq_des"]), kp=num_array(m["kp"]),
                        kd=num_array(m["kd"]), tau_ff=num_array(m["tau_ff"]),
                        mode=CommandMode(int(m["mode"])), stamp_ns=int(m["stamp_ns"]))


def load_frames(path, start: float | None = None, end: float | None = None, status: ReadStatus | None = None):
    """All recorded SensorFrames (scans and faults attached) between ``start`` and ``end``
    seconds after the first frame, in recorded order."""
    frames: list[SensorFrame] = []
    scans: dict[int, list] = {}
    faults: dict[int, list] = {}
    for c, _t, data in iter_messages(path, (FRAME_TOPIC, SCAN_TOPIC, FAULT_TOPIC), status):
        m = json.loads(data)
        if c.topic == FRAME_TOPIC:
            frames.append(frame_from_json(m))
        elif c.topic == SCAN_TOPIC:
            scans.setdefault(int(m["frame_stamp_ns"]), []).append((int(m["index"]), scan_from_json(m)))
        else:
            faults.setdefault(int(m["frame_stamp_ns"]), []).extend(m["faults"])
    for fr in frames:
        if fr.stamp_ns in scans:
            fr.scans = [s for _, s in sorted(scans.pop(fr.stamp_ns), key=lambda x: x[0])]
        if fr.stamp_ns in faults:
            fr.faults = list(faults.pop(fr.stamp_ns))
    if frames and (start is not None or end is not None):
        t0 = frames[0].stamp_ns
        lo = -math.inf if start is None else t0 + start * 1e9
        hi = math.inf if end is None else t0 + end * 1e9
        frames = [f for f in frames if lo <= f.stamp_ns <= hi]
    return frames


def load_commands(path, status: ReadStatus | None = None) -> list[dict]:
    """The recorded ``/control/command`` messages as dicts of numpy arrays (tau_fb, tau_total too)."""
    out = []
    for _c, _t, data in iter_messages(path, (COMMAND_TOPIC,), status):
        m = json.loads(data)
        out.append({k: (num_array(v) if isinstance(v, list) else v) for k, v in m.items()})
    return out


def _open_limits(n: int = 12) -> JointLimits:
    inf = np.full(n, np.inf)
    return JointLimits(q_min=-inf, q_max=inf.copy(), tau_max=inf.copy(), dq_max=inf.copy(),
                       kp_max=np.inf, kd_max=np.inf)


# --------------------------------------------------------------------------- backend
class ReplayRobot(RobotInterface):
    """Plays back ``/hal/frame`` of a log.

    ``start``/``end``: seconds after the first recorded frame. ``rate``: 0 hands frames out as
    fast as they are read; 1.0 paces them at recorded speed, 2.0 twice as fast, ...
    ``limits``: the robot's joint limits (for the base class's clamping and limit check);
    by default unbounded and the limit check is off, so that the replayed controller sees
    exactly what the recorded one saw (recorded device faults still latch).
    ``loop``: start over at the end instead of raising ReplayEnded.
    """

    def __init__(self, path, start: float | None = None, end: float | None = None, rate: float = 0.0,
                 limits: JointLimits | None = None, check_joint_limits: bool | None = None,
                 loop: bool = False):
        self.path = str(path)
        self.status = ReadStatus()
        self.frames = load_frames(self.path, start, end, self.status)
        if not self.frames:
            raise LogError(f"{self.path}: no sensor frames on {FRAME_TOPIC} in the requested range")
        n = self.frames[0].joints.q.shape[0]
        if check_joint_limits is None:
            check_joint_limits = limits is not None
        super().__init__(limits if limits is not None else _open_limits(n), check_joint_limits)
        if rate < 0:
            raise ValueError("rate must be >= 0")
        self.rate = float(rate)
        self.loop = loop
        self.index = 0
        self.commands: list[JointCommand] = []
        self._t_wall0: float | None = None

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def done(self) -> bool:
        return self.index >= len(self.frames)

    @property
    def progress(self) -> float:
        return self.index / len(self.frames)

    @property
    def truncated(self) -> bool:
        return self.status.truncated

    def _read(self) -> SensorFrame:
        if self.index >= len(self.frames):
            if not self.loop:
                raise ReplayEnded(f"replay of {self.path} ended after {len(self.frames)} frames")
            self.index = 0
            self._t_wall0 = None
        fr = self.frames[self.index]
        if self.rate > 0:
            now = time.monotonic()
            if self._t_wall0 is None:
                self._t_wall0 = now
            due = self._t_wall0 + (fr.stamp_ns - self.frames[0].stamp_ns) * 1e-9 / self.rate
            if due > now:
                time.sleep(due - now)
        self.index += 1
        return _copy_frame(fr)

    def _write(self, cmd: JointCommand) -> None:
        self.commands.append(cmd.copy())

    def recorded_commands(self) -> list[dict]:
        return load_commands(self.path)


def _copy_frame(f: SensorFrame) -> SensorFrame:
    """A fresh frame, so a consumer editing arrays in place cannot change the replay."""
    j, i, lc = f.joints, f.imu, f.load_cells
    return SensorFrame(
        f.stamp_ns,
        JointStates(j.q.copy(), j.dq.copy(), j.tau.copy(), j.temperature.copy(), j.fault.copy(), j.stamp_ns),
        ImuSample(i.orientation.copy(), i.angular_velocity.copy(), i.linear_acceleration.copy(), i.stamp_ns),
        LoadCellSample(lc.values.copy(), lc.kind, lc.stamp_ns),
        [LidarScan(s.angles.copy(), s.ranges.copy(), s.sensor_position.copy(), s.sensor_orientation.copy(),
                   s.range_max, s.stamp_ns) for s in f.scans],
        list(f.faults))
