"""Names every part checks the same way, written once: the scenario's `placement` section and
the wire's host keys both accept a `fleet host` name only if it matches `HOST_NAME_PATTERN`."""

from __future__ import annotations

import re

HOST_NAME_PATTERN = re.compile(r"[a-z0-9_-]{1,64}")
"""A `fleet host` daemon's name: it becomes a key chunk and a file name."""
