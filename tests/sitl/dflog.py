"""A tiny dataflash (.BIN) writer for the log-check tests: FMT records, then PL and MODE rows in
ArduCopter's formats (AC_PrecLand/LogStructure.h, ArduCopter's MODE), read back by pymavlink's DFReader."""

from __future__ import annotations

import struct
from pathlib import Path

_HEAD = b"\xa3\x95"
_FMT_ID, _PL_ID, _MODE_ID = 128, 200, 201


def _fmt(type_id: int, length: int, name: str, fmt: str, cols: str) -> bytes:
    return _HEAD + struct.pack("<BBB4s16s64s", _FMT_ID, type_id, length, name.encode(), fmt.encode(), cols.encode())


def write_log(path: Path, pl_rows: list[tuple[float, int, int]], modes: list[tuple[float, int]]) -> Path:
    """pl_rows: (time s, TAcq, LastMeasMS); modes: (time s, ModeNum). Times since boot."""
    out = bytearray()
    out += _fmt(_FMT_ID, 89, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns")
    out += _fmt(_PL_ID, 50, "PL", "QBBfffffffIIB", "TimeUS,Heal,TAcq,pX,pY,vX,vY,mX,mY,mZ,LastMeasMS,EKFOutl,Est")
    out += _fmt(_MODE_ID, 14, "MODE", "QMBB", "TimeUS,Mode,ModeNum,Rsn")
    rows = [(t, b"pl", (a, m)) for t, a, m in pl_rows] + [(t, b"mode", (n,)) for t, n in modes]
    for t, kind, v in sorted(rows, key=lambda r: r[0]):
        us = int(round(t * 1e6))
        if kind == b"pl":
            out += _HEAD + struct.pack("<BQBBfffffffIIB", _PL_ID, us, 1, v[0], 1.0, 2.0, 0, 0, 0, 0, 20.0, v[1], 0, 1)
        else:
            out += _HEAD + struct.pack("<BQBBB", _MODE_ID, us, v[0], v[0], 2)
    path.write_bytes(bytes(out))
    return path
