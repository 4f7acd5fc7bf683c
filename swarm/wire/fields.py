"""Fields in the semantics of Goby3's DCCL, and the bit packing of the acoustic messages.

A field is declared by a minimum, a maximum and a resolution, which give its size,
ceil(log2((max − min)/resolution + 1)) bits; a value is sent as round((value − min)/resolution),
clamped to the range (and reported so) or, for an angle, wrapped. ``_Writer`` packs fields most
significant bit first, ``_Reader`` reads them back. The messages built of them are in
``swarm.wire.acoustic``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from swarm.wire.messages import WireError


@dataclass(frozen=True)
class Quantity:
    """One field: [minimum, maximum] at ``resolution`` (DCCL's semantics). ``wrap``: an angle,
    taken modulo (maximum − minimum) instead of clamped."""

    name: str
    minimum: float
    maximum: float
    resolution: float
    wrap: bool = False

    @property
    def levels(self) -> int:
        """Codes the field takes: the range's points at ``resolution`` (both bounds included), or
        for an angle the turn cut into ``step``-wide codes (the maximum is the minimum)."""
        if self.wrap:
            # An even count: the turn's middle (0 for an angle in [−π, π)) is a code.
            return 2 * math.ceil((self.maximum - self.minimum) / (2 * self.resolution) - 1e-9)
        return int(round((self.maximum - self.minimum) / self.resolution)) + 1

    @property
    def step(self) -> float:
        """The spacing of the codes: ``resolution``; for an angle the turn divided evenly into
        ``levels``, at most ``resolution`` (2π is no multiple of 0.01 rad: a code spacing of exactly
        ``resolution`` would leave a wider gap where the turn closes)."""
        if self.wrap:
            return (self.maximum - self.minimum) / self.levels
        return self.resolution

    @property
    def bits(self) -> int:
        return max(1, math.ceil(math.log2(self.levels)))

    def code(self, value: float) -> tuple[int, bool]:
        """The integer sent for ``value``, and whether it was out of range (clamped)."""
        if not math.isfinite(value):
            return 0, True
        if self.wrap:
            span = self.maximum - self.minimum
            value = self.minimum + (value - self.minimum) % span
            return int(round((value - self.minimum) / self.step)) % self.levels, False
        clamped = value < self.minimum or value > self.maximum
        value = min(max(value, self.minimum), self.maximum)
        return int(round((value - self.minimum) / self.resolution)), clamped

    def value(self, code: int) -> float:
        return self.minimum + code * self.step


@dataclass(frozen=True)
class Counted:
    """A field of whole numbers 0 … count − 1."""

    name: str
    count: int

    @property
    def bits(self) -> int:
        return max(1, math.ceil(math.log2(self.count)))


class Writer:
    def __init__(self) -> None:
        self.value = 0
        self.n = 0

    def put(self, code: int, bits: int) -> None:
        self.value = (self.value << bits) | (code & ((1 << bits) - 1))
        self.n += bits

    def bytes(self) -> bytes:
        n_bytes = -(-self.n // 8)
        return (self.value << (8 * n_bytes - self.n)).to_bytes(n_bytes, "big")


class Reader:
    def __init__(self, data: bytes) -> None:
        self.value = int.from_bytes(data, "big")
        self.left = 8 * len(data)
        self.total = self.left

    def get(self, bits: int) -> int:
        if bits > self.left:
            raise WireError("acoustic frame: truncated message")
        self.left -= bits
        return (self.value >> self.left) & ((1 << bits) - 1)

    def align(self) -> None:
        self.left -= self.left % 8


def whole_bytes(bits: int) -> int:
    return -(-bits // 8)
