"""Path metrics shared by the demo and the core walk: a planned path against references.

Path costs are eq. (4) costs under the true c1 [W m]; the metrics are percentages.
"""

from __future__ import annotations


class PathComparison:
    """Mixin: path percentages from the true costs of the planned, optimal and batch paths."""

    path_cost_true: float
    optimum_cost_true: float
    batch_path_cost_true: float

    @property
    def delta_percent(self) -> float:
        """Planned path's true cost above the true optimum [%]."""
        return 100.0 * (self.path_cost_true / self.optimum_cost_true - 1.0)

    @property
    def online_vs_batch_percent(self) -> float:
        """Online model's path cost relative to the batch model's (true costs) [%]."""
        return 100.0 * (self.path_cost_true / self.batch_path_cost_true - 1.0)
