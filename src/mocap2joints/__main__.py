"""``python -m mocap2joints`` == the ``mocap2joints`` command."""

from mocap2joints.cli import main

raise SystemExit(main())
