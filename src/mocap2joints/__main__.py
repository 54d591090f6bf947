"""``python -m mocap2joints`` == the ``mocap2joints`` command."""

from .cli import main

raise SystemExit(main())
