"""Truncated and corrupted C3D files end in a one-line error, never in ezc3d.

ezc3d trusts the section sizes a file announces; cut at 522 bytes the sample made it
segfault, at 720 bytes spin forever, at 693 bytes return 270 garbage frames.  These
run in a subprocess so that a regression shows as a signal or a timeout, not as a
dead test session.
"""

import struct
import subprocess
import sys

import pytest

from mocap2joints.errors import FileFormatError
from mocap2joints.io.c3d import read_c3d
from mocap2joints.io.c3dcheck import check_c3d_structure
from mocap2joints.resources import sample_data_dir

SAMPLE = sample_data_dir() / "trials" / "S1_g001.c3d"


def _cli(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "mocap2joints", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("cut", [522, 693, 720])
def test_truncated_c3d_is_one_line_exit_2(tmp_path, cut):
    f = tmp_path / "cut.c3d"
    f.write_bytes(SAMPLE.read_bytes()[:cut])
    r = _cli("inspect", f)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert len(r.stderr.strip().splitlines()) == 1 and "truncated" in r.stderr


def test_every_truncation_point_is_refused_before_ezc3d(tmp_path):
    data = SAMPLE.read_bytes()
    layout = check_c3d_structure(SAMPLE)
    assert (layout.points, layout.frames, layout.float_data) == (19, 270, True)
    assert layout.data_offset + layout.data_bytes <= len(data)
    f = tmp_path / "cut.c3d"
    for cut in range(0, layout.data_offset + layout.data_bytes, 97):  # every section
        f.write_bytes(data[:cut])
        with pytest.raises(FileFormatError):
            check_c3d_structure(f)


def _patched(tmp_path, offset, fmt, value):
    b = bytearray(SAMPLE.read_bytes())
    struct.pack_into(fmt, b, offset, value)
    f = tmp_path / "patched.c3d"
    f.write_bytes(bytes(b))
    return f


@pytest.mark.parametrize(("offset", "fmt", "value", "words"), [
    (1, "<B", 0x51, "0x50"),                 # not the C3D key
    (0, "<B", 1, "block 1"),                 # parameters inside the header
    (512 + 3, "<B", 86, "processor type"),   # MIPS: ezc3d cannot read it
    (512 + 2, "<B", 200, "200 blocks"),      # parameter section beyond the end
    (8, "<H", 9000, "9000 frames"),          # more frames than stored
    (16, "<H", 2, "overlaps"),               # data inside the parameter section
])
def test_corrupted_header_fields(tmp_path, offset, fmt, value, words):
    f = _patched(tmp_path, offset, fmt, value)
    with pytest.raises(FileFormatError) as ei:
        read_c3d(f)
    assert words in str(ei.value) and "\n" not in str(ei.value)


def test_corrupted_parameter_offset_is_refused(tmp_path):
    # the first entry's 16-bit offset to the next one sits after its name
    data = SAMPLE.read_bytes()
    nchar = abs(struct.unpack_from("<b", data, 516)[0])
    f = _patched(tmp_path, 516 + 2 + nchar, "<H", 0xFFF0)
    with pytest.raises(FileFormatError, match="points to the next entry|past"):
        read_c3d(f)


def test_intact_file_still_reads():
    t = read_c3d(SAMPLE)
    assert t.n_frames == 270 and t.n_markers == 19
