"""The benchmarks' stored references: a JSON file of one object, read whole and replaced whole
(written beside it, then renamed, so that a run stopped mid-write leaves the old file)."""
from __future__ import annotations

import json
import os


def load(path: str) -> dict:
    if not os.path.exists(path):
        return {}
    with open(path) as f:
        return json.load(f)


def save(path: str, stored: dict):
    with open(path + '.tmp', 'w') as f:
        json.dump(stored, f, indent=1, sort_keys=True)
    os.replace(path + '.tmp', path)
