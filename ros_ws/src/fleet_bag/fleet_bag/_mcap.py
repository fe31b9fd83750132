"""Low-level MCAP (v0) record layout shared by the writer and the reader.

Reference: https://mcap.dev/spec. Every record is ``opcode u8 | length u64 | content``;
strings are ``u32 length + UTF-8``, byte arrays ``u32`` (schema) or ``u64`` (chunk,
attachment) length-prefixed, maps ``u32 byte-length + entries``.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping

MAGIC = b'\x89MCAP0\r\n'

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_ATTACHMENT = 0x09
OP_ATTACHMENT_INDEX = 0x0A
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

REC_HEADER = struct.Struct('<BQ')
#: opcode, record length, channel id, sequence, log time, publish time (31 bytes).
MSG_HEADER = struct.Struct('<BQHIQQ')
MSG_FIXED = 2 + 4 + 8 + 8
U16 = struct.Struct('<H')
U32 = struct.Struct('<I')
U64 = struct.Struct('<Q')


def s(text: str) -> bytes:
    raw = text.encode('utf-8')
    return U32.pack(len(raw)) + raw


def b32(data: bytes) -> bytes:
    return U32.pack(len(data)) + data


def smap(data: Mapping[str, str]) -> bytes:
    body = b''.join(s(k) + s(v) for k, v in data.items())
    return U32.pack(len(body)) + body


def record(opcode: int, content: bytes) -> bytes:
    return REC_HEADER.pack(opcode, len(content)) + content
