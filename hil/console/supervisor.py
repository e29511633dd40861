"""The supervisor of `hil ctl`: SupervisorRef frames with a correct alive counter and profile 2 CRC.

    sup = SupervisorTx(codec)
    sup.follow(view.rx.stats("SupervisorRef").last_counter)   # continue a counter heard on the bus
    bus.send(sup.frame(SupervisorRequest.RUN, 40.0))

The codec writes the CRC with the message's data id (E2EDataID + counter, docs/wire-contract.md), which
is what `can.player` or cantools alone cannot. The counter: a supervisor that starts while another one's
frames are on the bus continues their counter (the controller's receiver sees one stream); after a
silence longer than the controller's resynchronisation time (``can.e2e_resync_after``) any counter is
accepted as a new reference, which is why `hil ctl` listens that long before it sends.
"""

from __future__ import annotations

import math

import can

from hil.errors import HilError
from hil.protocol.codec import Codec
from hil.protocol.messages import SupervisorRef, SupervisorRequest


class SupervisorTx:
    """SupervisorRef frames; one alive counter (0..15, +1 per frame)."""

    def __init__(self, codec: Codec):
        self.codec = codec
        self.tx = codec.sender("Supervisor")
        spec = codec.spec("SupervisorRef").signal("w_ref")
        self.w_min, self.w_max = spec.minimum, spec.maximum
        self.counter = 0

    def follow(self, last_counter: int) -> None:
        """Continue after ``last_counter`` (a counter heard on the bus; < 0: none heard, start at 0)."""
        self.counter = (last_counter + 1) & 0x0F if last_counter >= 0 else 0

    def check_speed(self, w: float) -> float:
        if not (isinstance(w, (int, float)) and math.isfinite(w) and self.w_min <= w <= self.w_max):
            raise HilError(f"--speed {w!r}: must be a finite speed within the frame's range "
                           f"[{self.w_min:g}, {self.w_max:g}] rad/s")
        return float(w)

    def frame(self, request: SupervisorRequest, w_ref: float = 0.0) -> can.Message:
        msg = self.tx.encode(SupervisorRef(request, w_ref), counter=self.counter)
        self.counter = (self.counter + 1) & 0x0F
        return msg
