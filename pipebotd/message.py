"""The base of the daemon's own messages (what goes on the bus and into the recording).

Its own module so that pure layers (the plan, the mission's messages, the operator's
protocol) can define messages without importing the bus and its asyncio.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Message(BaseModel):
    """Base of the daemon's own messages: immutable, no unknown fields."""

    model_config = ConfigDict(frozen=True, extra="forbid")
