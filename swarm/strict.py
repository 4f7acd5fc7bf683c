"""The base of every settings model: unknown keys and non-finite numbers are errors, a validated
model does not change afterwards, and the docstring under each field is its description (in the
mission file's JSON Schema and reference page, ``swarm.mission.reference``)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, use_attribute_docstrings=True)
