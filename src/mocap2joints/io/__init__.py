"""Readers and writers: one module per format.

Marker recordings: :func:`read_markers` / :func:`write_markers` (C3D, TRC, Qualisys
TSV, wide CSV).  Joint-angle tables: :func:`read_angle_table` /
:func:`write_angle_table` (CSV, Parquet, OpenSim ``.mot``).  Every writer is atomic.
"""

from mocap2joints.io.markers import detect_format, read_markers, write_markers
from mocap2joints.io.tables import read_angle_table, write_angle_table

__all__ = [
    "detect_format",
    "read_markers",
    "write_markers",
    "read_angle_table",
    "write_angle_table",
]
