"""The documentation stays true to the code: the topics page, relative links, a short README."""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import unquote

from terrain_som import contract

ROOT = Path(__file__).resolve().parents[1]
REGENERATE = (
    "python -c 'from terrain_som.contract import topics_markdown as t; "
    'print(t(), end="")\' > docs/topics.md'
)
LINK = re.compile(r'\[[^\]]*\]\(([^)\s]+)\)')


def pages() -> list[Path]:
    return [ROOT / 'README.md', *sorted((ROOT / 'docs').glob('*.md'))]


def test_topics_page_is_generated_from_the_contract():
    text = (ROOT / 'docs' / 'topics.md').read_text()
    assert text == contract.topics_markdown(), f'docs/topics.md is stale; run: {REGENERATE}'


def test_every_relative_link_points_to_a_file():
    broken = []
    for page in pages():
        text = re.sub(r'```.*?```', '', page.read_text(), flags=re.S)
        for target in LINK.findall(text):
            if re.match(r'[a-z]+:', target) or target.startswith('#'):
                continue
            path = unquote(target.split('#', 1)[0])
            if not (page.parent / path).exists():
                broken.append(f'{page.relative_to(ROOT)}: {target}')
    assert not broken, 'links to missing files:\n' + '\n'.join(broken)


def test_readme_is_short():
    lines = (ROOT / 'README.md').read_text().count('\n')
    assert lines < 250, f'README.md has {lines} lines; move detail to docs/'
