"""One safe reader for NumPy ``.npz`` archives (priors, ``GT.npz``).

``np.load`` on an untrusted file can unpickle code (``allow_pickle=True``), and a
small archive can declare members that expand to many GiB (a zip bomb).  This
reader never unpickles and checks, **before reading anything**:

* the file is a zip archive (a renamed ``.npy``, a truncated or foreign file is a
  one-line :class:`~mocap2joints.errors.FileFormatError`);
* every member's declared uncompressed size and its ``.npy`` header (dtype and
  shape: ``prod(shape) * itemsize``) stay within ``max_bytes`` (default
  :data:`MAX_MEMBER_BYTES`), and the archive's total within ``max_total_bytes``;
* no member holds Python objects (``dtype=object``, which would need a pickle).

``zipfile`` stops a member's decompression at its declared size and checks the
CRC, so a member cannot expand past what was checked.  Typed accessors
(:func:`float_array`, :func:`str_array`) turn a wrong dtype (a string array where
numbers are expected) into the same one-line error.
"""

from __future__ import annotations

import zipfile
import zlib
from pathlib import Path

import numpy as np

from mocap2joints.errors import FileFormatError

__all__ = ["read_npz", "float_array", "str_array", "MAX_MEMBER_BYTES", "MAX_MEMBERS"]

#: Largest array one member may hold [bytes] (256 MiB: a prior is ~2 kB, GT.npz of
#: 10^5 postures ~12 MB).
MAX_MEMBER_BYTES = 256 * 2**20
#: Most members an archive may have.
MAX_MEMBERS = 1000

_NPY_MAGIC = b"\x93NUMPY"


def read_npz(path: str | Path, /, *, what: str, max_bytes: int = MAX_MEMBER_BYTES,
             max_total_bytes: int | None = None) -> dict[str, np.ndarray]:
    """Read every array of an ``.npz`` archive, safely (module docstring).

    Parameters
    ----------
    path : path-like
        The archive.
    what : str
        What the file is, for messages (``"prior"``, ``"ground truth"``).
    max_bytes : int
        Largest decoded size of one member [bytes].
    max_total_bytes : int, optional
        Largest decoded size of all members together (default ``4 * max_bytes``).

    Returns
    -------
    dict
        Member name (without ``.npy``) -> array.

    Raises
    ------
    FileFormatError
        Missing or unreadable file, not a zip archive, a member that is not a
        ``.npy`` array, holds objects, or exceeds the limits (one line, the file named).
    """
    path = Path(path)
    total_limit = 4 * max_bytes if max_total_bytes is None else max_total_bytes

    def fail(msg: str) -> FileFormatError:
        return FileFormatError(f"cannot read {what}: {msg}", path=path)

    out: dict[str, np.ndarray] = {}
    with _open_archive(path, fail) as zf:
        infos = zf.infolist()
        if len(infos) > MAX_MEMBERS:
            raise fail(f"{len(infos)} members (more than {MAX_MEMBERS})")
        total = 0
        for info in infos:
            if info.is_dir():
                continue
            arr = _member_array(zf, info, max_bytes=max_bytes, fail=fail)
            total += arr.nbytes
            if total > total_limit:
                raise fail(f"arrays add up to more than {total_limit} bytes")
            out[info.filename[:-4]] = arr
    return out


def _open_archive(path: Path, fail) -> zipfile.ZipFile:
    """The zip archive at ``path``; ``fail(message)`` for an unreadable file or a ``.npy``."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(_NPY_MAGIC))
    except OSError as exc:
        raise fail(exc.strerror or str(exc)) from None
    if head == _NPY_MAGIC:
        raise fail("this is a single .npy array, not an .npz archive (write it with "
                   "np.savez(path, name=array, ...))")
    try:
        return zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise fail(f"not an .npz (zip) archive ({exc})") from None


def _member_array(zf: zipfile.ZipFile, info: zipfile.ZipInfo, *, max_bytes: int,
                  fail) -> np.ndarray:
    """The array of one archive member: a ``.npy`` within ``max_bytes``, read whole."""
    name = info.filename
    if not name.endswith(".npy"):
        raise fail(f"member {name!r} is not a .npy array")
    if info.file_size > max_bytes:
        raise fail(f"member {name!r} declares {info.file_size} bytes uncompressed "
                   f"(limit {max_bytes})")
    try:
        with zf.open(info) as member:
            return _read_member(member, name=name, max_bytes=max_bytes, fail=fail)
    except (zipfile.BadZipFile, zlib.error, OSError, ValueError, EOFError,
            NotImplementedError, RuntimeError) as exc:  # CRC, truncation, method
        raise fail(f"member {name!r} is corrupt ({type(exc).__name__}: {exc})") from None


def _read_member(member, *, name: str, max_bytes: int, fail) -> np.ndarray:
    """Check a ``.npy`` member's header against the limits, then read it (no pickles)."""
    fmt = np.lib.format
    try:
        version = fmt.read_magic(member)
        if version == (1, 0):
            shape, fortran, dtype = fmt.read_array_header_1_0(member)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = fmt.read_array_header_2_0(member)
        else:
            raise ValueError(f"unsupported .npy version {version}")
    except ValueError as exc:
        raise fail(f"member {name!r} is not a valid .npy array ({exc})") from None
    if dtype.hasobject:
        raise fail(f"member {name!r} holds Python objects (a pickle); refused")
    count = int(np.prod(shape, dtype=object)) if shape else 1
    nbytes = count * dtype.itemsize
    if nbytes > max_bytes:
        raise fail(f"member {name!r} declares shape {shape} of {dtype} = {nbytes} bytes "
                   f"(limit {max_bytes})")
    if nbytes == 0:
        return np.zeros(shape, dtype=dtype)
    data = member.read(nbytes + 1)
    if len(data) != nbytes:
        raise fail(f"member {name!r} holds {len(data)} bytes of data, its header says "
                   f"{nbytes} (truncated or padded)")
    arr = np.frombuffer(data, dtype=dtype, count=count)
    if fortran:
        return np.asfortranarray(arr.reshape(tuple(shape)[::-1]).T).copy(order="C")
    return arr.reshape(tuple(shape)).copy()


def float_array(data: dict[str, np.ndarray], key: str, /, *, path: str | Path,
                what: str) -> np.ndarray:
    """``data[key]`` as a float array; a non-numeric or non-finite-able dtype is an error.

    Raises
    ------
    FileFormatError
        The array holds strings, bytes or other non-numeric values (named).
    """
    a = data[key]
    if a.dtype.kind not in "biuf":
        raise FileFormatError(f"{what}: array {key!r} holds {a.dtype} values, expected "
                              "numbers", path=path)
    return a.astype(float)


def str_array(data: dict[str, np.ndarray], key: str, /, *, path: str | Path,
              what: str) -> np.ndarray:
    """``data[key]`` as a unicode array (names); numbers are accepted and formatted."""
    a = data[key]
    if a.dtype.kind == "S":
        try:
            return np.char.decode(a, "utf-8").astype(np.str_)
        except UnicodeDecodeError:
            raise FileFormatError(f"{what}: array {key!r} is not UTF-8 text",
                                  path=path) from None
    if a.dtype.kind not in "Ubiu":
        raise FileFormatError(f"{what}: array {key!r} holds {a.dtype} values, expected "
                              "names", path=path)
    return np.atleast_1d(a).astype(np.str_)
