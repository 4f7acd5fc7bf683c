"""The base of every settings model: unknown keys and non-finite numbers are errors, and a
validated model does not change afterwards."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
