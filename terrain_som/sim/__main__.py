"""``python -m terrain_som.sim yard|trails|zigzag --out PATH``: see :mod:`terrain_som.sim.cli`."""

from terrain_som.sim.cli import main

raise SystemExit(main())
