"""Reading a user's YAML file (a scenario, a hosts file, a study file): one place for what can be wrong
with the file itself, so every kind of input names it the same way.

The callers turn :class:`YamlFileError` into their own subsystem's error
(ScenarioError, HostsError, StudyError) with the file's name in front.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

#: No input file of the fleet comes near this; a larger one is a mistake (a bag, an image, /dev/zero).
MAX_FILE_BYTES = 16 * 1024 * 1024


class YamlFileError(ValueError):
    """What is wrong with the file as a YAML text file (not with its content)."""


def read_yaml(path: str | Path, kind: str) -> Any:
    """The parsed document of ``path``, a ``kind`` ("scenario", "hosts file", ...) written as YAML.

    Raises:
        YamlFileError: missing, unreadable, not a regular file, too large, not UTF-8 text, not YAML.
    """
    p = Path(path)
    try:
        if p.exists() and not p.is_file():  # a directory, a FIFO, /dev/zero: nothing to read
            raise YamlFileError("not a regular file")
        if p.exists() and p.stat().st_size > MAX_FILE_BYTES:
            raise YamlFileError(f"{p.stat().st_size} bytes: larger than any {kind} ({MAX_FILE_BYTES} bytes at most)")
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise YamlFileError(f"cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise YamlFileError(f"not a UTF-8 text file (byte {exc.start}): a {kind} is a YAML text file") from exc
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise YamlFileError(f"not valid YAML: {exc}") from exc
    except RecursionError as exc:
        raise YamlFileError("YAML nested too deeply") from exc
