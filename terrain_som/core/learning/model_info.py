"""The description of a learned model: the core of terrain_som/model_info (JSON-able).

One layout for the robot's learner and the fleet's (a costmap node reads either): version,
samples, refit point, lattice, fields and units, the last refit, terrain types, the
descriptor profile and the scaler.  docs/design/messages.md.
"""

from __future__ import annotations

from typing import Any

from terrain_som.core.descriptor import COST_FIELDS, FIELD_UNITS


def _rounded(v: float, digits: int) -> float | None:
    return None if v != v else round(v, digits)


def describe_model(
    som: Any,
    settings: Any,
    profile: Any,
    refits: int,
    types: Any,
    finished_unix_s: float,
    counts: dict[str, int],
    duration_s: float = float('nan'),
) -> dict[str, Any]:
    """Return the model_info description of ``som`` (NaN times: no refit yet, None).

    ``counts``: the model's ``version``, its ``samples`` and its ``refit_point``.
    """
    scaler = som.scaler_
    return {
        'version': int(counts['version']),
        'samples': int(counts['samples']),
        'refit_point': int(counts['refit_point']),
        'lattice': {'rows': settings.rows, 'cols': settings.cols},
        'fields': list(profile.fields),
        'units': {f: FIELD_UNITS[f] for f in profile.fields},
        'predicted': list(COST_FIELDS),
        'refit': {
            'count': int(refits),
            'finished_unix_s': _rounded(finished_unix_s, 3),
            'duration_s': _rounded(duration_s, 4),
        },
        'terrain_types': None if types is None else types.to_dict(),
        'descriptor': profile.name,
        'scaler': None if scaler is None else scaler.to_dict(),
    }
