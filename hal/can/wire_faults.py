"""Wire faults injected on the host's side of the CAN buses (``--fault frame-loss``, a silent
motor): the bus manager's part that loses frames in both directions and marks the joints whose
command or reply was lost, so that a gather does not wait for a reply that cannot come."""
from __future__ import annotations

import numpy as np


class WireFaults:
    """Mixed into :class:`footfall.hal.can.bus.BusManager`, whose constructor sets ``_faulty``
    (one attribute test per frame when off), ``loss_p``, ``_rng``, ``_silent``, ``_lost`` and
    ``n_lost``; its frame paths call ``_drop_tx`` / ``_drop_rx`` while ``_faulty``."""

    def set_frame_loss(self, p: float, seed: int | None = None) -> None:
        """Lose each frame with probability ``p`` in both directions, host-side (0: off)."""
        self.loss_p = float(p)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._faulty = self.loss_p > 0 or bool(self._silent)

    def set_silent(self, joint: int, on: bool) -> None:
        """Joint's motor stops answering (its replies never reach the host)."""
        key = (int(self.bus_of_joint[joint]), int(self.cfg.motor_id[joint]))
        if on:
            self._silent.add(key)
        else:
            self._silent.discard(key)
        self._faulty = self.loss_p > 0 or bool(self._silent)

    def _mark_lost(self, j: int) -> None:
        if not self._lost[j] and self._pending[j] and not self.got[j]:
            self._lost[j] = 1
            self.n_lost += 1  # the gather need not wait for a reply that cannot come

    def _drop_tx(self, bs, j: int) -> bool:
        if self.loss_p > 0 and self._rng.random() < self.loss_p:
            bs.lost_tx += 1
            self._mark_lost(j)
            return True
        return False

    def _drop_rx(self, bs, msg) -> bool:
        reply = msg.arbitration_id == self.cfg.master_id and not msg.is_extended_id and msg.data
        if reply and self._silent and (bs.index, msg.data[0]) in self._silent:
            j = bs.reply_map.get(msg.data[0])
            if j is not None:
                self._mark_lost(j)
            return True
        if self.loss_p > 0 and self._rng.random() < self.loss_p:
            bs.lost_rx += 1
            if reply:
                j = bs.reply_map.get(msg.data[0])
                if j is not None:
                    self._mark_lost(j)
            return True
        return False
