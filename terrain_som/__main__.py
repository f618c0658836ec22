"""``python -m terrain_som`` runs the terrain_som command line."""

import sys

from terrain_som.cli import main

sys.exit(main())
