"""The benchmark commands run and print their tables (their timings are figures, not tested)."""

from __future__ import annotations

import re

import pytest

pytestmark = pytest.mark.slow  # compiles and runs every benchmark


def table_rows(text: str, first_cell: str) -> list[list[str]]:
    """Cells of the Markdown table rows of ``text`` whose first cell is ``first_cell``."""
    rows = []
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip('|').split('|')]
        if line.startswith('|') and cells[0] == first_cell:
            rows.append(cells)
    return rows


@pytest.mark.timeout(400)
def test_bench_som_prints_training_and_prediction_rows(capsys) -> None:
    from terrain_som.apps.bench.som import main

    assert (
        main(
            [
                '--repeat',
                '1',
                '--epochs',
                '3',
                '--lattices',
                '4',
                '6',
                '--predict-n',
                '5000',
                '--no-minisom',
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    for side in (4, 6):
        (train, predict) = table_rows(out, f'{side}x{side}')
        assert float(train[3]) > 0 and float(train[4]) > 0  # wall and CPU seconds
        assert 0 < float(train[7]) < 100  # quantization error
        assert float(predict[2]) > 0  # us per feature
    (costmap,) = table_rows(out, '1000x1000')
    assert costmap[1] == '6x6' and float(costmap[2]) > 0


@pytest.mark.parametrize(
    'name, args',
    [
        ('planner', ['--runs', '1', '--size', '200']),
        ('conversions', ['--runs', '1', '--width', '64', '--height', '48']),
        ('costmap', ['--runs', '1']),
        ('features', ['--runs', '1']),
    ],
)
def test_small_benchmarks_run(name, args, capsys) -> None:
    from terrain_som.apps import bench

    assert bench.run(name, args) == 0
    out = capsys.readouterr().out
    assert re.search(r'^\|.*\d', out, re.M), out


def test_bench_name_help_shows_the_benchmarks_options(capsys) -> None:
    from terrain_som.cli import main

    with pytest.raises(SystemExit) as done:
        main(['bench', 'som', '--help'])
    assert done.value.code == 0
    assert '--repeat' in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(['bench', '--help'])
    out = capsys.readouterr().out
    assert 'planner: equation (4)' in out and 'bench NAME --help' in out


def test_bench_command_passes_options_after_the_name_to_the_benchmark(capsys) -> None:
    import runpy
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / 'terrain_som' / 'cli' / 'bench.py'
    main = runpy.run_path(str(script))['main']  # terrain_som bench
    with pytest.raises(SystemExit) as done:
        main(['som', '--help'])
    assert done.value.code == 0
    assert '--repeat' in capsys.readouterr().out
    with pytest.raises(SystemExit) as done:
        main(['nonesuch'])
    assert done.value.code == 2
