"""Shared behaviour of the frozen config dataclasses (policy, training, ...)."""
from __future__ import annotations

import dataclasses
import json
from typing import Any


class JsonConfig:
    """Mixin for frozen dataclasses: checked ``replace``, and a JSON round trip
    that rejects unknown fields (so a checkpoint of another version fails loudly)."""

    def replace(self, **overrides):
        names = {f.name for f in dataclasses.fields(self)}
        bad = sorted(set(overrides) - names)
        if bad:
            raise ValueError(f"unknown {type(self).__name__} fields {bad}; valid fields are {sorted(names)}")
        return dataclasses.replace(self, **overrides)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any]):
        names = {f.name for f in dataclasses.fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            raise ValueError(f"unknown {cls.__name__} fields {bad}; valid fields are {sorted(names)}")
        return cls(**d)

    @classmethod
    def from_json(cls, s: str):
        return cls.from_dict(json.loads(s))
