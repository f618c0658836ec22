"""Tests of terrain_som.eval: the quick protocol end to end, M_GP^tt, paths, CSV data."""

import csv
import json
import re

import numpy as np
import pytest

from terrain_som.cli import evaluate
from terrain_som.core.planner import PAPER_GRID_SHAPE
from terrain_som.core.table1 import TERRAINS, reference_means, reference_stds
from terrain_som.eval.datasets import load_dataset
from terrain_som.eval.gp import GPCostModel, TerrainGPModel, select_lowest_variance
from terrain_som.eval.metrics import table_is_consistent
from terrain_som.eval.protocol import reference_path_evaluation

COLUMNS = ('s1', 's2', 's3', 'a1', 'a2', 'c1', 'c2', 'c3', 'label', 'true_label')


def blobs(n_per: int, rng: np.random.Generator, spread: float = 0.05) -> tuple:
    """(n, 8) descriptors of 7 Gaussian feature blobs with Table 1 cost draws, labels."""
    centres = np.column_stack(
        [
            np.linspace(0.1, 0.9, 7),
            np.linspace(0.9, 0.1, 7),
            np.full(7, 0.05),
            np.linspace(-30, 30, 7),
            np.array([0, 25, -25, 10, -10, 30, -30.0]),
        ]
    )
    lab = np.repeat(np.arange(7), n_per)
    feats = centres[lab] + spread * rng.standard_normal((lab.size, 5)) * [1, 1, 0.1, 20, 20]
    costs = reference_means()[lab] + reference_stds()[lab] * rng.standard_normal((lab.size, 3))
    return np.column_stack([feats, costs]), lab


# ----------------------------------------------------------------------------- M_GP^tt


def test_select_lowest_variance_hand_made():
    means = np.array([[[1.0, 10.0], [2.0, 20.0]], [[3.0, 30.0], [4.0, 40.0]]])
    stds = np.array([[[0.5, 0.1], [0.2, np.nan]], [[0.4, 0.1], [0.3, 0.9]]])
    mu, sd, idx = select_lowest_variance(means, stds)
    # row 0: cost 0 -> model 1 (0.4 < 0.5), cost 1 tie -> model 0; row 1: model 0, NaN loses
    assert idx.tolist() == [[1, 0], [0, 1]]
    assert mu.tolist() == [[3.0, 10.0], [2.0, 40.0]]
    assert sd.tolist() == [[0.4, 0.1], [0.2, 0.9]]


@pytest.mark.parametrize('select', ['relative', 'latent', 'predictive'])
def test_terrain_gp_returns_the_lowest_variance_terrain_gp(select):
    rng = np.random.default_rng(3)
    X, lab = blobs(25, rng)
    keep = np.isin(lab, [0, 6])
    tt = TerrainGPModel(subset=None, max_iter=40, select=select).fit(
        X[keep, :5], X[keep, 5:], lab[keep]
    )
    assert tt.terrains == [0, 6]
    Q = np.vstack([X[lab == 0][:5, :5], X[lab == 6][:5, :5]])
    mean, std, chosen = tt.predict(Q)
    outs = {k: tt.models_[k].predict_full(Q) for k in (0, 6)}
    for j in range(3):
        if select == 'relative':
            key = {
                k: o[2][:, j] / np.sqrt(tt.models_[k].prior_variance(j)) for k, o in outs.items()
            }
        else:
            key = {k: o[2 if select == 'latent' else 1][:, j] for k, o in outs.items()}
        expect = np.where(key[6] < key[0], 6, 0)
        assert chosen[:, j].tolist() == expect.tolist()
        for row, k in enumerate(expect):
            assert mean[row, j] == outs[k][0][row, j]
            assert std[row, j] == outs[k][1][row, j]
    if select == 'relative':
        # near its own data each terrain's GP is the most certain one
        assert chosen[:5].tolist() == [[0, 0, 0]] * 5 and chosen[5:].tolist() == [[6, 6, 6]] * 5


def test_gp_cost_model_learns_a_smooth_cost_and_validates():
    rng = np.random.default_rng(0)
    F = rng.uniform(-1, 1, (120, 2))
    C = np.column_stack([3 * F[:, 0] + 0.05 * rng.standard_normal(120), F[:, 1] ** 2])
    gp = GPCostModel(subset=80, max_iter=60).fit(F, C)
    assert gp.n_train_ == 80
    Q = rng.uniform(-0.8, 0.8, (50, 2))
    mean, std, latent = gp.predict_full(Q)
    assert np.max(np.abs(mean[:, 0] - 3 * Q[:, 0])) < 0.3
    assert np.all(latent <= std + 1e-12) and np.all(std > 0)
    with pytest.raises(ValueError, match='NaN'):
        GPCostModel().fit(np.array([[np.nan], [1.0]]), np.ones((2, 1)))
    with pytest.raises(ValueError, match='not fitted'):
        GPCostModel().predict(Q)


# ----------------------------------------------------------------------------- paths


def test_reference_as_predictor_gives_zero_delta_and_worse_predictor_positive():
    from terrain_som.sim.scenarios import zigzag_terrain

    terrain = zigzag_terrain()
    ref = reference_means()[terrain, 0]
    ev = reference_path_evaluation(ref, ref)
    assert abs(ev.delta_percent) <= 1e-9
    assert abs(ev.cost - ev.reference_cost) <= 1e-9 * ev.reference_cost
    # a predictor blind to the hard areas (flat everywhere) walks straight through them
    flat = np.full(PAPER_GRID_SHAPE, 10.6)
    ev2 = reference_path_evaluation(flat, ref)
    assert ev2.delta_percent > 1.0 and ev2.cost > ev.reference_cost


# ----------------------------------------------------------------------------- end to end


def _md_section(md: str, heading: str) -> str:
    start = md.index(heading)
    nxt = md.find('\n## ', start + 1)
    return md[start : nxt if nxt >= 0 else None]


def _row(section: str, key: str) -> list[str]:
    for line in section.splitlines():
        if f'(`{key}`)' in line:
            return [c.strip() for c in line.strip().strip('|').split('|')][1:]
    raise AssertionError(f'no row for {key}')


@pytest.fixture(scope='module')
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('quick')
    argv = [
        '--quick',
        '--out',
        str(out),
        '--no-progress',
        '--n-trail',
        '700',
        '--n-test',
        '1400',
        '--n-test-labelled',
        '400',
        '--trials',
        '2',
        '--grids',
        '2',
        '--gp-subset',
        '150',
        '--gp-tt-subset',
        '60',
        '--gp-max-iter',
        '20',
        '--minisom-epochs',
        '1',
    ]
    rc = evaluate.main(argv)
    res = json.loads((out / 'report.json').read_text())
    md = (out / 'report.md').read_text()
    return rc, res, md, out


@pytest.mark.slow
def test_quick_protocol_sanity_checks_pass(quick_run):
    rc, res, md, out = quick_run
    assert rc == 0, [k for k, ok in res['checks'].items() if not ok]
    assert all(res['checks'].values()) and len(res['checks']) >= 8
    for n in (10, 20, 30):
        assert res['R_ref'][f'SOM3_{n}']['mean'][0] > res['R_ref'][f'SOM_{n}']['mean'][0]
    assert res['paths']['models']['SOM3_10']['delta_mean'] < 3.0
    for name in ('fig2_predicted_c2.png', 'fig4_paths.png', 'fig5_umatrix.png'):
        assert (out / name).stat().st_size > 5000
    assert (out / 'data' / 'trails.npz').exists()  # cached simulator data


@pytest.mark.slow
def test_quick_protocol_tables_consistent(quick_run):
    _, res, md, _ = quick_run
    for t in ('table5', 'table6'):
        assert table_is_consistent(res[t]['table'])
        assert len(res[t]['table']) == res[t]['n_clusters']
        assert 2 <= res[t]['n_clusters'] <= 30
    assert res['dataset']['T_all'] == 700 and res['dataset']['G_labelled'] == 400
    for block in ('R_ref', 'R_gptt', 'R_all', 'R_true'):
        for key, s in res[block].items():
            a = np.asarray(s['trials'])
            assert np.all((a >= 0) & (a <= 100)), (block, key)
            np.testing.assert_allclose(s['mean'], a.mean(axis=0))
    assert 'GP_tt' in res['R_ref'] and 'GP_tt' not in res['R_all']
    for key, rec in res['paths']['models'].items():
        assert len(rec['delta']) == 2
        assert min(rec['delta']) >= -1e-9, key
        c_ref = res['paths']['reference_optimum']
        np.testing.assert_allclose(rec['delta'], 100 * (np.asarray(rec['C']) - c_ref) / c_ref)
    assert res['paths']['models']['M_ref']['delta'] == pytest.approx([0, 0], abs=1e-9)


@pytest.mark.slow
def test_quick_markdown_numbers_equal_json(quick_run):
    _, res, md, _ = quick_run
    for heading, block, paper in (
        ('## Table 2 (top)', 'R_ref', 'table2_R_ref'),
        ('## Table 3', 'R_all', 'table3_R_all'),
    ):
        sec = _md_section(md, heading)
        for key, s in res[block].items():
            cells = _row(sec, key)
            for j in range(3):
                m, sd = (float(v) for v in cells[2 * j].split('±'))
                assert m == round(s['mean'][j], 1) and sd == round(s['std'][j], 1)
                p = res['paper'][paper].get(key)
                assert cells[2 * j + 1] == (f'{p[j]:.1f}' if p else '-')
    sec = _md_section(md, '## Table 4')
    for key, rec in res['paths']['models'].items():
        cells = _row(sec, key)
        assert float(cells[0]) == round(rec['C_mean'], 1)
        assert float(cells[2]) == pytest.approx(round(rec['delta_mean'], 2), abs=1e-12)
    sec = _md_section(md, '## Table 5')
    assert f'({res["table5"]["n_clusters"]} clusters' in sec
    rows = [r for r in sec.splitlines() if re.match(r'\| \d+ \|', r)]
    ours = rows[: res['table5']['n_clusters']]
    for line, row in zip(ours, res['table5']['table']):
        vals = [float(v) for v in line.strip('|').split('|')[1:-1]]
        assert vals == [round(v, 1) for v in row]


# ----------------------------------------------------------------------------- external data


def _write(path, X, label, true):
    with path.open('w', newline='') as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for row, a, b in zip(X, label, true):
            w.writerow([repr(float(v)) for v in row] + [int(a), int(b)])


@pytest.mark.slow
def test_external_csv_dataset_runs(tmp_path):
    rng = np.random.default_rng(5)
    T, tl = blobs(30, rng)
    G, gt = blobs(12, rng)
    gl = np.where(rng.random(gt.size) < 0.5, gt, -1)
    data = tmp_path / 'mydata'
    data.mkdir()
    _write(data / 'T_all.csv', T, tl, tl)
    _write(data / 'G.csv', G, gl, np.full(gt.size, -1))  # true terrain unknown
    ds = load_dataset(data)
    np.testing.assert_array_equal(ds.T, T)
    assert ds.G_labels.tolist() == gl.tolist()
    out = tmp_path / 'out'
    rc = evaluate.main(
        [
            '--trails',
            str(data),
            '--out',
            str(out),
            '--quick',
            '--no-progress',
            '--no-figures',
            '--trials',
            '1',
            '--grids',
            '1',
            '--lattices',
            '10',
            '--gp-subset',
            '60',
            '--gp-tt-subset',
            '20',
            '--gp-max-iter',
            '10',
            '--epochs',
            '50',
            '--minisom-epochs',
            '1',
        ]
    )
    res = json.loads((out / 'report.json').read_text())
    assert rc in (0, 1)  # sanity thresholds are for the simulator; consistency must hold
    assert res['dataset']['T_all'] == 210 and res['dataset']['G'] == 84
    assert res['R_true'] == {}  # no true labels in this data set
    assert res['dataset']['source'] == str(data)
    ok = {k: v for k, v in res['checks'].items() if 'beats' not in k and 'Delta <' not in k}
    assert all(ok.values()), ok
    np.testing.assert_allclose(res['M_ref']['mean'][3], T[tl == 3, 5:].mean(axis=0))


def test_external_dataset_errors(tmp_path):
    rng = np.random.default_rng(1)
    T, tl = blobs(3, rng)
    d = tmp_path / 'bad'
    d.mkdir()
    _write(d / 'T_all.csv', T, tl, tl)
    with pytest.raises(ValueError, match='G.csv'):
        load_dataset(d)
    _write(d / 'G.csv', T, np.full(tl.size, 9), tl)
    with pytest.raises(ValueError, match='G_labels must be -1 or 0..6'):
        load_dataset(d)
    (d / 'G.csv').write_text('a,b\n1,2\n')
    with pytest.raises(ValueError, match='header'):
        load_dataset(d)
    assert (
        evaluate.main(
            ['--trails', str(tmp_path / 'nope'), '--out', str(tmp_path / 'o'), '--no-progress']
        )
        == 2
    )
    assert len(TERRAINS) == 7
