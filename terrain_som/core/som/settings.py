"""SomSettings: the SOM's and the learning schedule's hyper-parameters, validated once.

The lattice and Kohonen parameters (paper section 4) and the refit schedule of
:mod:`terrain_som.core.learning.schedule`; the learner node builds them from its
parameters of the same names.  docs/design/som.md.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class SomSettings:
    """Lattice rows x cols, gain G0, learning rate mu, gain decay alpha, refit schedule, seed.

    Defaults are the paper's (10 x 10, G0 = 10, mu = 0.99, alpha = 0.05, 300 epochs); a
    refit runs at every t = min_samples + j * retrain_every descriptors.
    """

    rows: int = 10  # lattice rows
    cols: int = 10  # lattice columns
    #: Initial neighbourhood gain G0 [lattice units], > 0.
    gain: float = 10.0
    #: Learning rate mu in (0, 1].
    learning_rate: float = 0.99
    #: Gain decay alpha in [0, 1): G <- (1 - alpha) G after each epoch.
    gain_decay: float = 0.05
    epochs: int = 300  # epochs of a full refit
    min_samples: int = 50  # descriptors before the first refit
    retrain_every: int = 100  # new descriptors between refits
    #: Seed of every random choice of the learner (>= 0).
    seed: int = 0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type == 'int':
                low = 0 if f.name == 'seed' else 1
                if isinstance(value, bool) or int(value) != value or value < low:
                    kind = 'a non-negative' if low == 0 else 'a positive'
                    raise ValueError(f'{f.name} must be {kind} integer, got {value!r}')
                object.__setattr__(self, f.name, int(value))
            else:
                object.__setattr__(self, f.name, float(value))
        if not (self.gain > 0.0 and math.isfinite(self.gain)):
            raise ValueError(f'gain must be > 0, got {self.gain!r}')
        if not 0.0 < self.learning_rate <= 1.0:
            raise ValueError(f'learning_rate must be in (0, 1], got {self.learning_rate!r}')
        if not 0.0 <= self.gain_decay < 1.0:
            raise ValueError(f'gain_decay must be in [0, 1), got {self.gain_decay!r}')

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """Return the setting names (also the learner node's parameter names)."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_mapping(cls, params: Mapping[str, Any]) -> SomSettings:
        """Build from the entries of ``params`` named as the settings (others ignored)."""
        return cls(**{n: params[n] for n in cls.names()})

    @classmethod
    def build(cls, settings: SomSettings | None = None, **changes: Any) -> SomSettings:
        """Return ``settings`` (default: the defaults) with the fields in ``changes`` replaced."""
        settings = cls() if settings is None else settings
        return dataclasses.replace(settings, **changes) if changes else settings

    def as_dict(self) -> dict[str, Any]:
        """Return the settings by name, in field order (what learner.json records)."""
        return dataclasses.asdict(self)

    @property
    def n_nodes(self) -> int:
        """Prototypes of the lattice (rows * cols)."""
        return self.rows * self.cols

    def new_som(self, som_class: type, dim: int, seed: int | None = None) -> Any:
        """Return a fresh, unfitted ``som_class`` of these settings (default seed: ``seed``)."""
        return som_class(
            rows=self.rows,
            cols=self.cols,
            dim=dim,
            gain=self.gain,
            learning_rate=self.learning_rate,
            gain_decay=self.gain_decay,
            seed=self.seed if seed is None else seed,
        )
