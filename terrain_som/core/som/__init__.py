"""The Self-Organizing Map of the paper: estimator, prediction, persistence, kernels.

- :mod:`.estimator`: :class:`SelfOrganizingMap` (``fit``, ``partial_fit``, ``predict``,
  metrics, U-matrix), the scikit-learn-style API the rest of terrain_som uses;
- :mod:`.knn`: :func:`knn_predict`, the k-nearest-prototype IDW prediction (M_SOM_k);
- :mod:`.persistence`: the .npz model file;
- :mod:`.settings`: :class:`SomSettings`; :mod:`.reference`: the plain rule (tests' oracle);
- :mod:`.training`, :mod:`.search`, :mod:`.update`: the numba training kernels (epoch
  loop, exact winner search, Kohonen updates).
"""

from terrain_som.core.som.estimator import SelfOrganizingMap
from terrain_som.core.som.knn import IDW_EPS, knn_predict
from terrain_som.core.som.persistence import FORMAT_VERSION, ModelFileError
from terrain_som.core.som.training import SKIP_FACTOR, neighbourhood_table

__all__ = [
    'FORMAT_VERSION',
    'IDW_EPS',
    'SKIP_FACTOR',
    'ModelFileError',
    'SelfOrganizingMap',
    'knn_predict',
    'neighbourhood_table',
]
