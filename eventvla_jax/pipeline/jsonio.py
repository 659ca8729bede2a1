"""JSON records on disk that are never half-written: ``write_json_atomic`` and ``read_json``."""
from __future__ import annotations

import json
import os
from typing import Any, Optional


def write_json_atomic(path: str, obj: Any, *, sort_keys: bool = True) -> None:
    """Write ``obj`` as JSON (indent 1, no final newline) to ``path`` via a temporary file, ``fsync`` and
    ``os.replace`` (a reader sees the old file or the new one, never a part); ``sort_keys=False`` keeps the
    dicts' own order."""
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1, sort_keys=sort_keys, default=str)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def normal(obj: Any) -> Any:
    """JSON-normal form (tuples -> lists, sorted keys, non-JSON values as strings): two settings compare
    equal after a round trip through a file."""
    return json.loads(json.dumps(obj, sort_keys=True, default=str))


def read_json(path: str) -> Optional[Any]:
    """The JSON document at ``path`` (None if there is no file); ValueError naming the file if it is
    unreadable."""
    if not os.path.exists(path):
        return None
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path} is unreadable ({e})") from e
