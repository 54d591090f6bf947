"""Structural check of a C3D file before ezc3d reads it.

ezc3d trusts the sizes a C3D file announces: a truncated or corrupted file makes it
read past the end of the file, which ends in a segmentation fault, an endless loop
or garbage frames.  :func:`check_c3d_structure` reads the 512-byte header and walks
the parameter section in pure Python, with every offset and size checked against
the file, so that only a file whose sections all fit reaches ezc3d.

Layout checked (C3D manual, "The C3D file format"):

* header (block 1): byte 0 = first parameter block (>= 2), byte 1 = ``0x50``;
  16-bit words: 2 = 3-D points, 3 = analog samples per 3-D frame, 4 / 5 = first /
  last frame, 7-8 = scale factor (float; negative = float data), 9 = first data
  block, 10 = analog samples per channel and frame;
* parameter section: 4 bytes (``nblocks`` at byte 2, processor type 84 Intel or
  85 DEC at byte 3), then groups and parameters, each entry with its name, a 16-bit
  offset to the next entry, its type (-1 char, 1 byte, 2 int16, 4 float), its
  dimensions and data, and a description; every entry must lie inside the
  ``nblocks`` blocks of the section;
* data section: ``frames * (4 * points + analog samples)`` values of 4 bytes
  (float) or 2 bytes (integer) from the data block on.
"""

from __future__ import annotations

import struct
from pathlib import Path

from mocap2joints.errors import FileFormatError
from mocap2joints.io.files import read_bytes

__all__ = ["check_c3d_structure", "C3DLayout"]

_BLOCK = 512
_HOW = "the file is truncated or corrupted; export it again from the capture software"


class C3DLayout:
    """Sizes of a C3D file as its header and parameters announce them.

    Attributes
    ----------
    points, analog_per_frame, frames : int
        3-D points, analog samples per 3-D frame, frames.
    float_data : bool
        Data stored as 32-bit floats (``False``: 16-bit integers).
    data_offset, data_bytes : int
        Byte offset and size of the data section.
    """

    def __init__(self, points: int, analog_per_frame: int, frames: int, float_data: bool,
                 data_offset: int, data_bytes: int):
        self.points = points
        self.analog_per_frame = analog_per_frame
        self.frames = frames
        self.float_data = float_data
        self.data_offset = data_offset
        self.data_bytes = data_bytes


def _dec_float(b: bytes) -> float:
    """A DEC (VAX F) 32-bit float: swap the 16-bit halves, read as IEEE, divide by 4."""
    return struct.unpack("<f", b[2:4] + b[0:2])[0] / 4.0


def check_c3d_structure(path: str | Path, /) -> C3DLayout:
    """Check that every section a C3D file announces lies inside the file.

    Parameters
    ----------
    path : str or Path
        The ``.c3d`` file.

    Returns
    -------
    C3DLayout
        The announced sizes (all checked against the file size).

    Raises
    ------
    FileFormatError
        Not a C3D file, an unsupported processor type, or a header, parameter or data
        section that does not fit in the file (naming the byte offset).
    """
    path = Path(path)
    data = read_bytes(path)

    def fail(what: str) -> FileFormatError:
        return FileFormatError(f"not a valid C3D file: {what}; {_HOW}", path=path)

    poff, pend, proc = _parameter_section(data, fail)
    params = _walk_parameters(data, poff, pend, fail)
    return _data_section(data, params, proc=proc, poff=poff, pend=pend, fail=fail)


def _parameter_section(data: bytes, fail) -> tuple[int, int, int]:
    """The parameter section's byte range ``[poff, pend)`` and the processor type.

    ``fail(what)`` makes the error for a header or section that is not valid.
    """
    size = len(data)
    if size < _BLOCK:
        raise fail(f"{size} bytes, shorter than the 512-byte header")
    if data[1] != 0x50:
        raise fail("byte 2 of the header is not the C3D key 0x50")
    pblock = data[0]
    if pblock < 2:
        raise fail(f"the header puts the parameters in block {pblock} (must be >= 2)")
    poff = (pblock - 1) * _BLOCK
    if poff + 4 > size:
        raise fail(f"the parameter section (byte {poff}) starts beyond the end of the file "
                   f"({size} bytes)")
    nblocks, proc = data[poff + 2], data[poff + 3]
    if proc not in (84, 85):
        raise fail(f"processor type {proc} (supported: 84 Intel, 85 DEC)")
    pend = poff + nblocks * _BLOCK
    if nblocks < 1 or pend > size:
        raise fail(f"the parameter section announces {nblocks} blocks (bytes {poff}-{pend}) "
                   f"but the file has {size} bytes")
    return poff, pend, proc


def _data_section(data: bytes, params: dict[str, int], *, proc: int, poff: int, pend: int,
                  fail) -> C3DLayout:
    """The data section the header announces, checked to lie inside the file.

    It must start after the parameter section (bytes ``poff`` to ``pend``, whole
    blocks) and hold its frames of points and analog samples before the end.
    """
    size = len(data)

    def word(i: int) -> int:  # 1-based 16-bit header word
        return int(struct.unpack_from("<H", data, 2 * (i - 1))[0])

    points, analog, first, last = word(2), word(3), word(4), word(5)
    scale = _dec_float(data[12:16]) if proc == 85 else struct.unpack_from("<f", data, 12)[0]
    dblock, analog_per_channel = word(9), word(10)
    if analog and (analog_per_channel == 0 or analog % analog_per_channel):
        raise fail(f"{analog} analog samples per frame are not a multiple of the "
                   f"{analog_per_channel} samples per channel")
    frames = last - first + 1
    if last == 0xFFFF or frames < 0:  # > 65535 frames: POINT:FRAMES holds the count
        frames = params.get("POINT:FRAMES", frames)
    if frames < 0:
        raise fail(f"the header's last frame {last} precedes its first frame {first}")
    if dblock < 2:
        raise fail(f"the header puts the data in block {dblock} (must be >= 2)")
    doff = (dblock - 1) * _BLOCK
    if doff < pend and frames and (points or analog):
        raise fail(f"the data section (block {dblock}) overlaps the parameter section "
                   f"(blocks {poff // _BLOCK + 1}-{pend // _BLOCK})")
    float_data = not (scale > 0)
    nbytes = frames * (4 * points + analog) * (4 if float_data else 2)
    if doff + nbytes > size:
        raise fail(f"the header announces {frames} frames of {points} points and {analog} "
                   f"analog samples ({nbytes} bytes from byte {doff}) but the file has "
                   f"{size} bytes")
    return C3DLayout(points, analog, frames, float_data, doff, nbytes)


def _parameter_data(data: bytes, p: int, end: int, fail, *, name: str,
                    pos: int) -> tuple[int, int | None]:
    """Check the type, dimensions and data of parameter ``name`` (entry at byte ``pos``).

    ``p``: the byte after its next-entry offset.  Returns the byte after its data and
    its value when it is an integer scalar (else ``None``).
    """
    if p + 2 > end:
        raise fail(f"the parameter {name!r} at byte {pos} runs past the section")
    kind, ndim = struct.unpack_from("<bb", data, p)
    p += 2
    if kind not in (-1, 1, 2, 4):
        raise fail(f"the parameter {name!r} at byte {pos} has type {kind}")
    if ndim < 0 or p + ndim > end:
        raise fail(f"the parameter {name!r} at byte {pos} has {ndim} dimensions")
    count = 1
    for d in data[p:p + ndim]:
        count *= d
    p += ndim
    nbytes = count * abs(kind)
    if p + nbytes > end:
        raise fail(f"the parameter {name!r} at byte {pos} holds {nbytes} bytes that "
                   "run past the parameter section")
    value = int(struct.unpack_from("<H", data, p)[0]) if ndim == 0 and kind == 2 else None
    return p + nbytes, value


def _walk_parameters(data: bytes, start: int, end: int, fail) -> dict[str, int]:
    """Walk the parameter entries between ``start`` and ``end`` (checked); a few values.

    Returns ``{"GROUP:NAME": value}`` for integer scalars (enough for ``POINT:FRAMES``).
    """
    pos = start + 4
    groups: dict[int, str] = {}
    found: dict[str, int] = {}
    seen = 0
    while True:
        if pos + 2 > end:
            raise fail(f"the parameter entry at byte {pos} runs past the parameter section")
        nchar = struct.unpack_from("<b", data, pos)[0]
        if nchar == 0:
            return found
        gid = struct.unpack_from("<b", data, pos + 1)[0]
        if gid == 0:
            raise fail(f"the parameter entry at byte {pos} has group id 0")
        p = pos + 2
        name = data[p:p + abs(nchar)].decode("latin-1").strip().upper()
        p += abs(nchar)
        if p + 2 > end:
            raise fail(f"the parameter {name!r} at byte {pos} runs past the parameter section")
        offset = struct.unpack_from("<H", data, p)[0]
        nxt = p + offset if offset else 0
        p += 2
        if gid < 0:  # a group: description only
            groups[-gid] = name
        else:
            p, value = _parameter_data(data, p, end, fail, name=name, pos=pos)
            if value is not None:
                found[f"{groups.get(gid, gid)}:{name}"] = value
        if p + 1 > end:
            raise fail(f"the entry {name!r} at byte {pos} runs past the parameter section")
        ndesc = struct.unpack_from("<b", data, p)[0]
        if ndesc < 0 or p + 1 + ndesc > end:
            raise fail(f"the entry {name!r} at byte {pos} has a description of {ndesc} bytes "
                       "past the parameter section")
        p += 1 + ndesc
        if nxt == 0:
            return found
        if nxt != p:  # ezc3d requires the next entry right after this one
            raise fail(f"the entry {name!r} at byte {pos} points to the next entry at byte "
                       f"{nxt}, not at byte {p}")
        pos = nxt
        seen += 1
        if seen > end - start:  # cannot happen (each entry advances), kept as a hard bound
            raise fail("the parameter section does not terminate")
