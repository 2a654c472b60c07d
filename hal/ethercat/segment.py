"""A segment described up front (what an ENI file does for a commercial master): the robot's
slaves with their identity and PDO layouts, and the logical process image they map into."""
from __future__ import annotations

from dataclasses import dataclass


from . import cia402
from .cia402 import PdoEntry, PdoLayout
from .esc import LOGICAL_BASE

VENDOR_FOOTFALL = 0x00000F0F  # an unregistered id for the emulated devices
PRODUCT_DRIVE = 0x00402001
PRODUCT_IMU = 0x00000101
PRODUCT_LOADCELL = 0x00000201

IMU_TXPDO = PdoLayout(0x1A00, tuple(
    [PdoEntry(0x6000, i + 1, f"q{'xyzw'[i]}", "f") for i in range(4)]
    + [PdoEntry(0x6010, i + 1, f"w{'xyz'[i]}", "f") for i in range(3)]
    + [PdoEntry(0x6020, i + 1, f"a{'xyz'[i]}", "f") for i in range(3)]
    + [PdoEntry(0x6030, 1, "counter", "H"), PdoEntry(0x6030, 2, "status", "H")]))


def loadcell_txpdo(n: int) -> PdoLayout:
    return PdoLayout(0x1A00, tuple([PdoEntry(0x6000, i + 1, f"f{i}", "f") for i in range(n)]
                                   + [PdoEntry(0x6010, 1, "status", "H")]))


@dataclass(frozen=True)
class SlaveDescription:
    name: str
    kind: str  # "drive", "imu", "loadcell"
    product_code: int
    rx: PdoLayout | None  # outputs (RxPDO)
    tx: PdoLayout | None  # inputs (TxPDO)
    vendor_id: int = VENDOR_FOOTFALL

    @property
    def out_size(self) -> int:
        return self.rx.size if self.rx else 0

    @property
    def in_size(self) -> int:
        return self.tx.size if self.tx else 0

    @property
    def expected_wkc(self) -> int:
        return (1 if self.in_size else 0) + (2 if self.out_size else 0)


def segment_for(cfg, n_load_cells: int = 4) -> list[SlaveDescription]:
    """The slaves of a robot in wiring order: one drive per joint (canonical order), IMU, load cells."""
    s = [SlaveDescription(n, "drive", PRODUCT_DRIVE, cia402.DRIVE_RXPDO, cia402.DRIVE_TXPDO)
         for n in cfg.joint_names]
    s.append(SlaveDescription("imu", "imu", PRODUCT_IMU, None, IMU_TXPDO))
    s.append(SlaveDescription("load_cells", "loadcell", PRODUCT_LOADCELL, None, loadcell_txpdo(n_load_cells)))
    return s


@dataclass
class Mapping:
    """Where one slave's PDOs sit: logical addresses and byte offsets in the LRW data."""

    out_logical: int
    out_offset: int
    in_logical: int
    in_offset: int


class ProcessImage:
    """All outputs first, then all inputs, contiguous from :data:`LOGICAL_BASE`."""

    def __init__(self, slaves: list[SlaveDescription], base: int = LOGICAL_BASE):
        self.base = base
        self.out_size = sum(s.out_size for s in slaves)
        self.in_size = sum(s.in_size for s in slaves)
        self.size = self.out_size + self.in_size
        self.mappings: list[Mapping] = []
        o, i = 0, self.out_size
        for s in slaves:
            self.mappings.append(Mapping(base + o, o, base + i, i))
            o += s.out_size
            i += s.in_size
        self.expected_wkc = sum(s.expected_wkc for s in slaves)
