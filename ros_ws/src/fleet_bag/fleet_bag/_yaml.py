"""Tiny block-style YAML emitter that mimics yaml-cpp's ``YAML::Dump`` layout.

rosbag2 writes metadata.yaml with yaml-cpp: block mappings, 2-space indentation,
sequences of mappings as ``- key: value`` indented under their parent key, empty
strings as ``""``, null as ``~``. PyYAML's default layout differs (unindented
sequences), so the documents are emitted here; the output is plain YAML 1.1/1.2
(checked with ``yaml.safe_load`` in the tests).
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence

_PLAIN = re.compile(r'^[A-Za-z_/][A-Za-z0-9_/.\-]*$')
_RESERVED = {
    'true', 'false', 'yes', 'no', 'on', 'off', 'null', 'y', 'n', '~',
}


def scalar(value: object) -> str:
    """Render one scalar."""
    if value is None:
        return '~'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    text = str(value)
    if _PLAIN.match(text) and text.lower() not in _RESERVED:
        return text
    # JSON strings (ASCII-escaped) are valid YAML double-quoted scalars.
    return json.dumps(text, ensure_ascii=True)


def _is_empty_container(value: object) -> bool:
    return isinstance(value, (Mapping, list, tuple)) and len(value) == 0


def _emit(value: object, indent: int, lines: list[str]) -> None:
    pad = ' ' * indent
    if isinstance(value, Mapping):
        for key, item in value.items():
            if isinstance(item, (Mapping, list, tuple)) and not _is_empty_container(item):
                lines.append(f'{pad}{scalar(key)}:')
                _emit(item, indent + 2, lines)
            elif _is_empty_container(item):
                lines.append(f'{pad}{scalar(key)}: {"{}" if isinstance(item, Mapping) else "[]"}')
            else:
                lines.append(f'{pad}{scalar(key)}: {scalar(item)}')
        return
    if isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        for item in value:
            if isinstance(item, Mapping) and item:
                sub: list[str] = []
                _emit(item, indent + 2, sub)
                sub[0] = f'{pad}- {sub[0][indent + 2:]}'
                lines.extend(sub)
            elif isinstance(item, (list, tuple)) and item:
                lines.append(f'{pad}-')
                _emit(item, indent + 2, lines)
            elif _is_empty_container(item):
                lines.append(f'{pad}- {"{}" if isinstance(item, Mapping) else "[]"}')
            else:
                lines.append(f'{pad}- {scalar(item)}')
        return
    lines.append(f'{pad}{scalar(value)}')


def dump(value: object) -> str:
    """Dump like ``YAML::Dump`` (no trailing newline; ``[]`` for an empty top-level list)."""
    if _is_empty_container(value):
        return '{}' if isinstance(value, Mapping) else '[]'
    lines: list[str] = []
    _emit(value, 0, lines)
    return '\n'.join(lines)
