"""mocap2joints: optical hand motion capture -> joint angles, synergy priors, MVE.

The public API is re-exported here; see the README for the data flow.
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
