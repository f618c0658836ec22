"""Published numbers of Faigl and Prágr, Tables 2-6 and section 4 timings (one place).

Correctness ratios in %, path costs in W * cells; model keys as in
:mod:`terrain_som.eval.protocol`.  Table 1 lives in :mod:`terrain_som.core.table1`.
See docs/design/evaluation.md.
"""

from __future__ import annotations

_SOM_KEYS = ('SOM_10', 'SOM_20', 'SOM_30', 'SOM3_10', 'SOM3_20', 'SOM3_30')


def _rows(
    keys: tuple[str, ...], c1: list[float], c2: list[float], c3: list[float]
) -> dict[str, list[float]]:
    return {k: [a, b, c] for k, a, b, c in zip(keys, c1, c2, c3)}


def _matrix(text: str) -> list[list[float]]:
    """Rows of a table typed as printed: one line a row, numbers apart (ints stay ints)."""
    return [
        [float(v) if '.' in v else int(v) for v in ln.split()]
        for ln in text.split('\n')
        if ln.strip()
    ]


#: Table 2, R against M_ref on the labelled test descriptors [%], model -> (c1, c2, c3).
TABLE2_R_REF: dict[str, list[float]] = _rows(
    ('GP_tt', 'GP') + _SOM_KEYS,
    [80.1, 56.3, 78.2, 75.3, 77.3, 87.5, 83.9, 73.4],
    [78.6, 78.0, 89.0, 85.0, 85.0, 85.3, 85.9, 73.5],
    [91.6, 89.8, 73.0, 72.5, 72.5, 73.4, 86.4, 73.5],
)
#: Table 2, R against M_GP^tt on the labelled test descriptors [%].
TABLE2_R_GPTT: dict[str, list[float]] = _rows(
    ('GP',) + _SOM_KEYS,
    [42.6, 48.1, 45.5, 45.8, 59.8, 61.5, 59.7],
    [69.7, 77.3, 75.7, 74.5, 79.2, 81.7, 80.4],
    [46.7, 61.3, 57.6, 50.6, 69.4, 66.1, 64.5],
)
#: Table 3, R_all against M_GP^tt on all test descriptors [%].
TABLE3_R_ALL: dict[str, list[float]] = _rows(
    ('GP',) + _SOM_KEYS,
    [46.7, 51.5, 50.8, 51.3, 56.0, 56.8, 56.6],
    [76.4, 82.3, 79.7, 78.9, 83.1, 83.8, 83.1],
    [55.5, 56.4, 55.2, 49.1, 60.7, 59.9, 58.4],
)
#: Table 4, path cost with c1: model -> (mean C, sigma C [W * cells], mean Delta, sigma Delta [%]).
TABLE4_PATHS: dict[str, list[float]] = {
    'GP_tt': [4318.1, 18.2, 1.5, 0.4],
    'GP': [4259.2, 5.7, 0.2, 0.1],
    'SOM3_10': [4281.8, 23.9, 0.7, 0.6],
    'clustering_classification': [4325.2, 23.2, 1.7, 0.5],
    'SOM_classification_10': [4494.7, 9.2, 5.7, 0.2],
}
#: Table 5, T_{i,l} [%] of the clustered trail descriptors (6 clusters), columns in
#: terrain_som.core.table1.TERRAINS order.
TABLE5_TRAIL: list[list[float]] = _matrix(
    """
    1.5  21.5   2.2  0.2  14.0  0.2   0.3
    0     0    18.7  0     0    1.9   0
    0     0     0    6.5   0    0    12.2
    16.4  0     0    0     0    0.2   0.5
    0     0     0    0     0    3.5   0
    0     0     0    0     0    0.2   0
    """
)
#: Table 6, T_{i,l} [%] of the clustered 10 x 10 prototypes (8 clusters).
TABLE6_PROTOTYPES: list[list[float]] = _matrix(
    """
    17  15   2  0  6  0   2
     0   0   0  6  0  0  12
     0   0  13  0  0  5   0
     0   0   0  3  0  0   6
     0   0   0  0  0  6   0
     0   0   0  2  0  1   0
     0   0   0  0  0  2   0
     0   0   0  0  0  2   0
    """
)
#: Section 4 timings on an Intel i7-8550U (C++ SOM, GPy GP).
TIMINGS: dict[str, object] = {
    'som_learn_s': {'10': 1.1, '20': 3.9, '30': 8.6},
    'som_predict_us': {'10': 0.5, '20': 2.0, '30': 4.5},
    'gp_learn_s': 113.9,
    'gp_predict_ms': 8.7,
}
#: Sizes of the paper's data set (section 4).
DATASET: dict[str, int] = {'T_all': 2177, 'G': 4355, 'G_labelled': 1153}

#: Everything above in one JSON-able dict (copied into the evaluation JSON).
PAPER: dict[str, object] = {
    'table2_R_ref': TABLE2_R_REF,
    'table2_R_gptt': TABLE2_R_GPTT,
    'table3_R_all': TABLE3_R_ALL,
    'table4_paths': TABLE4_PATHS,
    'table5_trail': TABLE5_TRAIL,
    'table5_clusters': len(TABLE5_TRAIL),
    'table6_prototypes': TABLE6_PROTOTYPES,
    'table6_clusters': len(TABLE6_PROTOTYPES),
    'timings': TIMINGS,
    'dataset': DATASET,
}
