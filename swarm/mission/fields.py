"""Field types every part of the mission schema shares: vectors, bounds, identifiers.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

RESERVED_IDS = frozenset(
    {"obstacles", "coordinator", "emulator", "link_emulator", "recorder", "world", "router"}
)
"""Names the runtime uses for its own processes and files; no vehicle may take one."""

AGENT_ID_PATTERN = r"^[a-z][a-z0-9_]{0,31}$"
"""Agent ids appear in key expressions and file names: lower-case letters, digits, underscores."""

MAX_TEAM = 64
"""The most vehicles a mission may have: a tick lists the live team and a broadcast relays the
formation vectors of every vehicle below its sender, and a receiver reads at most 64 of either."""

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Vec6 = Annotated[list[float], Field(min_length=6, max_length=6)]
Vec12 = Annotated[list[float], Field(min_length=12, max_length=12)]
PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]

