"""hal/can/rx_kernel.py: the compiled frame rules decode sensor frames as the scalar decoders of
hal/can/nodes.py do, and a lean udp bus's parsed rows give what its can.Message frames give."""
import numpy as np

from footfall.hal.can import nodes, rx_kernel
from footfall.hal.can.buses import frame


def _run(msgs, sensor):
    rows = rx_kernel.Rows()
    for m in msgs:
        rows.add(m, 0)
    st = np.zeros(4, dtype=np.int64)
    cnt = np.zeros((1, rx_kernel.N_COUNTS), dtype=np.int64)
    tables = np.full((1, 3, 0x800), -1, dtype=np.int64)
    tables[0, rx_kernel.T_SENSOR] = sensor
    load, load_status = np.zeros(4), np.zeros(4, dtype=np.int32)
    quat, gyro, accel = np.zeros(4), np.zeros(3), np.zeros(3)
    z8 = np.zeros(12, dtype=np.uint8)
    rx_kernel.handle(rows.out, rows.mem, 0, 0, rows.n, True, 0, rx_kernel.BUS, 0, tables, np.zeros(12, dtype=np.int64),
                     np.zeros(1, dtype=np.uint8), np.zeros((12, 8), dtype=np.uint8), z8.copy(), z8.copy(),
                     np.zeros(12, dtype=bool), z8.copy(), np.zeros((12, 8), dtype=np.uint8), load, load_status,
                     quat, gyro, accel, st, cnt, np.zeros(64, dtype=np.int64), np.zeros(64, dtype=np.uint8))
    return load, load_status, quat, gyro, accel, st, cnt[0]


def test_sensor_frames_decode_as_the_scalar_decoders():
    rng = np.random.default_rng(1)
    sensor = np.full(0x800, rx_kernel.NO_SENSOR, dtype=np.int64)
    sensor[0x100], sensor[0x101], sensor[0x102], sensor[0x200] = (rx_kernel.IMU_QUAT, rx_kernel.IMU_GYRO,
                                                                  rx_kernel.IMU_ACCEL, 2)
    for _ in range(200):
        q = rng.normal(size=4)
        w, a, f = rng.normal(size=3) * 5, rng.normal(size=3) * 20, float(rng.normal() * 300)
        st = int(rng.integers(0, 4))
        msgs = [frame(arbitration_id=0x100, data=bytearray(nodes.pack_quat(q / np.linalg.norm(q))), is_extended_id=False),
                frame(arbitration_id=0x101, data=bytearray(nodes.pack_gyro(w, 7, st)), is_extended_id=False),
                frame(arbitration_id=0x102, data=bytearray(nodes.pack_accel(a, 8, st)), is_extended_id=False),
                frame(arbitration_id=0x200, data=bytearray(nodes.pack_force(f, 9, st)), is_extended_id=False)]
        load, load_status, quat, gyro, accel, s, c = _run(msgs, sensor)
        ref_q, ref_w, ref_a = np.zeros(4), np.zeros(3), np.zeros(3)
        nodes.unpack_quat(msgs[0].data, ref_q)
        nodes.unpack_vec3(msgs[1].data, nodes.GYRO_SCALE, ref_w)
        nodes.unpack_vec3(msgs[2].data, nodes.ACCEL_SCALE, ref_a)
        ref_f, _, ref_st = nodes.unpack_force(msgs[3].data)
        np.testing.assert_allclose(quat, ref_q, rtol=0, atol=1e-15)
        assert np.array_equal(gyro, ref_w) and np.array_equal(accel, ref_a)
        assert load[2] == ref_f and load_status[2] == ref_st
        assert s[rx_kernel.S_IMU_SEEN] == 3 and s[rx_kernel.S_IMU_STATUS] == st
        assert c[rx_kernel.C_RX] == 4 and c[rx_kernel.C_MALFORMED] == 0 and c[rx_kernel.C_UNKNOWN] == 0


def test_wrong_lengths_unknown_ids_and_remote_frames_are_counted_not_decoded():
    sensor = np.full(0x800, rx_kernel.NO_SENSOR, dtype=np.int64)
    sensor[0x200] = 0
    msgs = [frame(arbitration_id=0x200, data=bytearray(8), is_extended_id=False),  # a load cell sends 4 bytes
            frame(arbitration_id=0x300, data=bytearray(4), is_extended_id=False),  # nobody's id
            frame(arbitration_id=0x200, is_remote_frame=True, dlc=4, is_extended_id=False),
            frame(arbitration_id=0x200, data=bytearray(4), is_extended_id=True)]
    msgs[0].data[:2] = b"\x10\x27"
    load, _, _, _, _, _, c = _run(msgs, sensor)
    assert load[0] == 0.0
    assert c[rx_kernel.C_RX] == 4 and c[rx_kernel.C_MALFORMED] == 2 and c[rx_kernel.C_UNKNOWN] == 2
