"""Protobuf messages read back without the protobuf package: the wire format, driven by the
``FileDescriptorSet`` the Foxglove SDK puts in each schema (the same bytes a client gets in the
server's advertisement and a reader in run.mcap's schema record).

``decode`` gives a dict of every field the schema names, defaults filled in (0, "", False, [],
a nested message's own defaults), enums as their numbers."""

from __future__ import annotations

import struct
from typing import Any

_DOUBLE, _FLOAT, _INT64, _UINT64, _INT32, _FIXED64, _FIXED32, _BOOL, _STRING = 1, 2, 3, 4, 5, 6, 7, 8, 9
_MESSAGE, _BYTES, _UINT32, _ENUM = 11, 12, 13, 14
_REPEATED = 3


def _varint(data: bytes, at: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[at]
        at += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, at
        shift += 7


def _fields(data: bytes) -> list[tuple[int, int, Any]]:
    """(field number, wire type, raw value) in order."""
    out, at = [], 0
    while at < len(data):
        tag, at = _varint(data, at)
        number, kind = tag >> 3, tag & 7
        if kind == 0:
            value, at = _varint(data, at)
        elif kind == 1:
            value, at = data[at : at + 8], at + 8
        elif kind == 2:
            size, at = _varint(data, at)
            value, at = data[at : at + size], at + size
        elif kind == 5:
            value, at = data[at : at + 4], at + 4
        else:
            raise ValueError(f"wire type {kind}")
        out.append((number, kind, value))
    return out


class Schema:
    """The message types of one ``FileDescriptorSet``, by full name (``foxglove.SceneUpdate``)."""

    def __init__(self, descriptor_set: bytes) -> None:
        self.types: dict[str, dict[int, tuple[str, int, int, str]]] = {}
        for number, _, file_bytes in _fields(descriptor_set):
            if number != 1:
                continue
            package = ""
            messages = []
            for n, _, value in _fields(file_bytes):
                if n == 2:
                    package = value.decode()
                elif n == 4:
                    messages.append(value)
            for message in messages:
                self._add(package, message)

    def _add(self, scope: str, descriptor: bytes) -> None:
        name, fields, nested = "", {}, []
        for n, _, value in _fields(descriptor):
            if n == 1:
                name = value.decode()
            elif n == 2:
                field: dict[int, Any] = {k: v for k, _, v in _fields(value)}
                type_name = field.get(6, b"").decode().lstrip(".")
                fields[field[3]] = (field[1].decode(), field.get(4, 1), field[5], type_name)
            elif n == 3:
                nested.append(value)
        full = f"{scope}.{name}" if scope else name
        self.types[full] = fields
        for message in nested:
            self._add(full, message)

    def decode(self, type_name: str, data: bytes) -> dict[str, Any]:
        fields = self.types[type_name]
        out: dict[str, Any] = {}
        for number, kind, raw in _fields(data):
            if number not in fields:
                continue
            name, label, ftype, sub = fields[number]
            if kind == 2 and ftype not in (_STRING, _BYTES, _MESSAGE):  # packed repeated scalars
                values = []
                at = 0
                while at < len(raw):
                    if ftype == _DOUBLE:
                        values.append(struct.unpack_from("<d", raw, at)[0])
                        at += 8
                    elif ftype in (_FLOAT, _FIXED32):
                        values.append(struct.unpack_from("<f" if ftype == _FLOAT else "<I", raw, at)[0])
                        at += 4
                    elif ftype == _FIXED64:
                        values.append(struct.unpack_from("<Q", raw, at)[0])
                        at += 8
                    else:
                        v, at = _varint(raw, at)
                        values.append(v)
                out.setdefault(name, []).extend(values)
                continue
            value = self._scalar(ftype, sub, raw)
            if label == _REPEATED:
                out.setdefault(name, []).append(value)
            else:
                out[name] = value
        for name, label, ftype, sub in fields.values():
            if name not in out:
                out[name] = [] if label == _REPEATED else self._default(ftype, sub)
        return out

    def _scalar(self, ftype: int, sub: str, raw: Any) -> Any:
        if ftype == _DOUBLE:
            return struct.unpack("<d", raw)[0]
        if ftype == _FLOAT:
            return struct.unpack("<f", raw)[0]
        if ftype == _STRING:
            return raw.decode()
        if ftype == _BYTES:
            return bytes(raw)
        if ftype == _MESSAGE:
            return self.decode(sub, raw)
        if ftype == _BOOL:
            return bool(raw)
        if ftype in (_FIXED64,):
            return struct.unpack("<Q", raw)[0]
        if ftype in (_FIXED32,):
            return struct.unpack("<I", raw)[0]
        return raw  # varints: ints and enums

    def _default(self, ftype: int, sub: str) -> Any:
        if ftype == _STRING:
            return ""
        if ftype == _BYTES:
            return b""
        if ftype == _MESSAGE:
            return self.decode(sub, b"")
        if ftype == _BOOL:
            return False
        return 0.0 if ftype in (_DOUBLE, _FLOAT) else 0


def decode(schema_name: str, schema_data: bytes, data: bytes) -> dict[str, Any]:
    """One message of the schema ``schema_name`` (a protobuf schema record's name and data)."""
    return Schema(schema_data).decode(schema_name, data)
