"""The Markdown and JSON report of ``terrain_som evaluate``, each number beside the paper's."""

from __future__ import annotations

import json
import math
from pathlib import Path

from terrain_som.core.descriptor import COST_FIELDS
from terrain_som.core.table1 import TERRAINS
from terrain_som.eval.protocol import FigureData
from terrain_som.eval.results import EvaluationResult, RatioSummary

#: Human-readable names of the model keys.
MODEL_NAMES: dict[str, str] = {
    'M_ref': 'M_ref',
    'GP_tt': 'M_GP^tt',
    'GP': 'M_GP',
    'clustering_classification': 'M_clustering-classification',
    'SOM_classification_10': 'M_SOM^10x10-classification',
}
for _n in (10, 20, 30):
    MODEL_NAMES[f'SOM_{_n}'] = f'M_SOM^{_n}x{_n}'
    MODEL_NAMES[f'SOM3_{_n}'] = f'M_SOM3^{_n}x{_n}'


def _fmt(v: float | None, nd: int = 1) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return '-'
    if abs(v) < 0.5 * 10.0**-nd:
        v = 0.0  # no "-0.00" for round-off below the printed precision
    return f'{v:.{nd}f}'


def _pm(m: float, s: float, nd: int = 1) -> str:
    return f'{_fmt(m, nd)} ± {_fmt(s, nd)}'


def _ratio_table(block: dict[str, RatioSummary], paper: dict, title: str) -> list[str]:
    head = ' | '.join(f'{c} ours | {c} paper' for c in COST_FIELDS)
    lines = [title, '', '| model | ' + head + ' |', '|---|' + '---|---|' * 3]
    for key, s in block.items():
        p = paper.get(key)
        cells = []
        for j in range(3):
            cells.append(_pm(s.mean[j], s.std[j]))
            cells.append(_fmt(p[j]) if p else '-')
        lines.append(f'| {MODEL_NAMES.get(key, key)} (`{key}`) | ' + ' | '.join(cells) + ' |')
    return lines + ['']


def _t_table(table: list[list[float]], paper: list[list[float]], title: str) -> list[str]:
    head = '| cluster | ' + ' | '.join(f'`{t}`' for t in TERRAINS) + ' | sum |'
    lines = [title, '', head, '|---|' + '---|' * (len(TERRAINS) + 1)]
    for i, row in enumerate(table):
        lines.append(f'| {i + 1} | ' + ' | '.join(_fmt(v) for v in row) + f' | {_fmt(sum(row))} |')
    lines += [
        f'| total | {" | ".join(_fmt(sum(col)) for col in zip(*table))} | '
        f'{_fmt(sum(map(sum, table)))} |',
        '',
        f'Paper ({len(paper)} clusters):',
        '',
        head,
        '|---|' + '---|' * (len(TERRAINS) + 1),
    ]
    for i, row in enumerate(paper):
        lines.append(f'| {i + 1} | ' + ' | '.join(_fmt(v) for v in row) + f' | {_fmt(sum(row))} |')
    return lines + ['']


def render_markdown(res: EvaluationResult) -> str:
    """Render the Markdown report of a result (all numbers come from ``res``)."""
    cfg, ds, tm, paper = res.config, res.dataset, res.timings, res.paper
    mode = 'quick (CI sanity run)' if cfg['quick'] else 'full protocol'
    L = [
        '# terrain_som evaluation (Faigl and Prágr, Tables 2-6)',
        '',
        f'Mode: **{mode}**; runtime {res.runtime_s:.1f} s on this machine.',
        '',
        f'Data: {ds.source}; T_all = {ds.T_all} descriptors (paper 2177), '
        f'G = {ds.G} (paper 4355), {ds.G_labelled} labelled (paper 1153), '
        f'{ds.n_grids} zig-zag grids. SOM: lattices '
        f'{", ".join(f"{n}x{n}" for n in cfg["lattices"])}, {cfg["epochs"]} epochs, '
        f'{cfg["trials"]} trials (paper 20). GP ({cfg["gp_kernel"]} ARD + white noise, '
        f'scikit-learn; paper GPy): M_GP on {res.gp.gp_train_size} descriptors of '
        f'T_all, M_GP^tt per terrain on '
        f'{", ".join(str(v) for v in res.gp.gp_tt_train_sizes.values())}; at most '
        f'{cfg["gp_max_iter"]} L-BFGS-B iterations per GP '
        f'({res.gp.convergence_warnings} fits stopped early or at a bound); M_GP^tt '
        f'picks the terrain GP of lowest {cfg["gp_tt_select"]} variance.',
        '',
        'Costs are in SI units: c1 [W], c2 [m/s], c3 [rad^2] (the paper prints c2 and c3 '
        'times 100). Correctness ratios R [%] (eq. 2) do not depend on that scale. '
        'Ours: mean ± standard deviation over the trials (GP and clustering models are '
        'deterministic, so their standard deviation is 0).',
        '',
    ]
    L += _ratio_table(
        res.R_ref,
        paper['table2_R_ref'],
        '## Table 2 (top): R against M_ref, labelled test descriptors',
    )
    L += _ratio_table(
        res.R_gptt,
        paper['table2_R_gptt'],
        '## Table 2 (bottom): R against M_GP^tt, labelled test descriptors',
    )
    L += _ratio_table(
        res.R_all, paper['table3_R_all'], '## Table 3: R_all against M_GP^tt, all test descriptors'
    )
    if res.R_true:
        L += _ratio_table(
            res.R_true,
            {},
            '## R against the true cost model (Table 1, simulator truth), every test descriptor',
        )
    p = res.paths
    L += [
        '## Table 4: path costs with c1 on the 380 x 30 zig-zag grids',
        '',
        f'Start (x, y) = (0, 10), goal (379, 15), 8-neighbourhood, eq. (4); costs in '
        f"{p.unit}. C = cost of the model's optimal path priced with M_ref; "
        f'Delta = 100 (C - C_ref) / C_ref. Reference optimum C_ref of grid 1: '
        f'{_fmt(p.reference_optimum)}.',
        '',
        '| model | C ours | sigma_C ours | Delta ours [%] | sigma_Delta ours [%] | '
        'C paper | sigma_C paper | Delta paper [%] | sigma_Delta paper [%] |',
        '|---|---|---|---|---|---|---|---|---|',
    ]
    for key, rec in p.models.items():
        pp = paper['table4_paths'].get(key)
        ours = [_fmt(rec.C_mean), _fmt(rec.C_std), _fmt(rec.delta_mean, 2), _fmt(rec.delta_std, 2)]
        theirs = [_fmt(v) for v in pp] if pp else ['-'] * 4
        L.append(f'| {MODEL_NAMES.get(key, key)} (`{key}`) | ' + ' | '.join(ours + theirs) + ' |')
    L.append('')
    t5, t6 = res.table5, res.table6
    L += _t_table(
        t5.table,
        paper['table5_trail'],
        f'## Table 5: T_i,l [%] of the clustered trail descriptors '
        f'({t5.n_clusters} clusters chosen by Davies-Bouldin; paper '
        f'{paper["table5_clusters"]})',
    )
    L += _t_table(
        t6.table,
        paper['table6_prototypes'],
        f'## Table 6: T_i,l [%] of the clustered {t6.lattice}x{t6.lattice} '
        f'prototypes, trial 1 ({t6.n_clusters} clusters; paper '
        f'{paper["table6_clusters"]})',
    )
    pt = paper['timings']
    L += [
        '## Timings (this run; paper: C++ SOM and GPy on an i7-8550U)',
        '',
        '| quantity | lattice | ours | MiniSom | paper |',
        '|---|---|---|---|---|',
    ]
    for n in cfg['lattices']:
        m = tm['minisom_learn_s'].get(str(n))
        mtxt = '-' if m is None else (f'{m:.2f} (scaled from {tm["minisom_epochs_run"]} epochs)')
        L.append(
            f'| SOM learning [s] | {n}x{n} | {tm["som_learn_s"][str(n)]:.3f} | {mtxt} | '
            f'{_fmt(pt["som_learn_s"].get(str(n)))} |'
        )
    for n in cfg['lattices']:
        L.append(
            f'| SOM prediction k=3 [us/descriptor] | {n}x{n} | '
            f'{tm["som_predict_us"][str(n)]:.3f} | - | '
            f'{_fmt(pt["som_predict_us"].get(str(n)))} |'
        )
    L += [
        f'| M_GP learning [s] ({res.gp.gp_train_size} descriptors, 3 GPs) | - | '
        f'{tm["gp_learn_s"]:.2f} | - | {pt["gp_learn_s"]} (all 2177) |',
        f'| M_GP^tt learning [s] (3 x {len(res.gp.gp_tt_train_sizes)} GPs) | - | '
        f'{tm["gp_tt_learn_s"]:.2f} | - | - |',
        f'| M_GP prediction [ms/descriptor/cost] | - | {tm["gp_predict_ms_per_cost"]:.4f} | '
        f'- | {pt["gp_predict_ms"]} |',
        '',
        'MiniSom runs its own online rule (asymptotic decay of sigma and learning rate from '
        'sigma = 10, lr = 0.99, Gaussian neighbourhood) on the same descriptors; its time '
        "for one or a few epochs is scaled linearly to the paper's epoch count. SOM "
        "prediction timing uses numba's thread pool on "
        f'{tm["som_predict_n"]} descriptors.',
        '',
        '## Figures',
        '',
        '- Fig. 2 style: ![predicted c2](fig2_predicted_c2.png)',
        '- Fig. 4 style: ![paths](fig4_paths.png)',
        '- Fig. 5 style: ![U-matrix](fig5_umatrix.png)',
        '',
        '## Sanity checks',
        '',
    ]
    for name, ok in res.checks.items():
        L.append(f'- {"PASS" if ok else "FAIL"}: {name}')
    L += [
        '',
        '## Where results may differ from the paper',
        '',
        "- Data are simulated (descriptor model and Table 1 cost draws), not the robot's "
        'recordings; T_all and G are independent draws of the same terrains.',
        "- GPs are scikit-learn's (z-scored inputs, ARD kernel, one optimizer start, "
        'training subsets as listed) instead of GPy on all descriptors; predictive '
        "standard deviations include the fitted noise (GPy's default).",
        '- Table 6 and the classification models use one k-means/Davies-Bouldin run per '
        'trial; the paper reports one selected SOM.',
        '',
    ]
    return '\n'.join(L)


def write_report(
    res: EvaluationResult, figs: FigureData, out: Path, figures: bool = True
) -> list[Path]:
    """Write report.md, report.json and (optionally) the three PNGs into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    if figures:
        from terrain_som.eval import figures as fig

        written += [
            fig.fig2_predicted_c2(figs, out / 'fig2_predicted_c2.png'),
            fig.fig4_paths(figs, res.paths, out / 'fig4_paths.png'),
            fig.fig5_umatrix(figs, out / 'fig5_umatrix.png'),
        ]
    (out / 'report.json').write_text(json.dumps(res.to_json(), indent=1, allow_nan=True))
    (out / 'report.md').write_text(render_markdown(res))
    return [out / 'report.md', out / 'report.json', *written]
