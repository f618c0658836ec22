"""Where the shared real-world test data is: one lookup for every test.

``$TERRAIN_SOM_FIXTURES`` if set, else ``<repository>/../shared/fixtures`` (CI checks
``../shared`` out beside the clone).  Tests skip, with :data:`MISSING` as the reason,
only where that folder is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def fixtures_dir() -> Path:
    """The fixtures folder (it may not exist: check with ``.is_dir()``)."""
    env = os.environ.get('TERRAIN_SOM_FIXTURES')
    return Path(env) if env else REPO / '..' / 'shared' / 'fixtures'


FIXTURES = fixtures_dir()
MISSING = (
    f'shared fixtures not found at {FIXTURES} (set TERRAIN_SOM_FIXTURES or put '
    f'shared/fixtures beside the repository)'
)


def fixture(*parts: str) -> Path | None:
    """``FIXTURES / parts`` if it exists, else None."""
    path = FIXTURES.joinpath(*parts)
    return path if path.exists() else None
