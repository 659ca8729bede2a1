"""Shared behaviour of the frozen config dataclasses (policy, training, ...)."""
from __future__ import annotations

import dataclasses
import json
from typing import Any


OMIT_DEFAULT = {"omit_default": True}
"""``dataclasses.field(metadata=OMIT_DEFAULT)``: a field added after records were written; :meth:`JsonConfig.to_dict`
leaves it out while it holds its default, so the dicts stored in earlier checkpoints and stage records (which lack it)
still compare equal, and :meth:`JsonConfig.from_dict` fills it in."""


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
        d = dataclasses.asdict(self)
        for f in dataclasses.fields(self):
            if f.metadata.get("omit_default") and d[f.name] == f.default:
                del d[f.name]
        return d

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
