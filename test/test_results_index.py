"""results/ is curated: its index (results/README.md) names every folder in it and no folder
that is gone, and the results hold data and their READMEs, not code (scripts live in
scripts/ or benchmarks/)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / 'results'
CODE = ('.py', '.patch', '.sh', '.diff')


def indexed(index: str) -> set[str]:
    """The folder names in the first column of the index's tables."""
    names: set[str] = set()
    for line in index.splitlines():
        if line.startswith('| `'):
            names.update(re.findall(r'`([^`/]+)`', line.split('|')[1]))
    return names


def test_the_index_names_every_folder_of_results_and_only_those():
    folders = {p.name for p in RESULTS.iterdir() if p.is_dir()}
    names = indexed((RESULTS / 'README.md').read_text())
    assert folders - names == set(), 'folders the index does not name'
    assert names - folders == set(), 'names in the index with no folder'


def test_results_hold_no_code():
    assert [str(p.relative_to(ROOT)) for p in RESULTS.rglob('*') if p.suffix in CODE] == []


def test_every_results_folder_has_a_readme():
    assert [p.name for p in RESULTS.iterdir() if p.is_dir() and not (p / 'README.md').exists()
            ] == []


def test_the_index_check_finds_a_missing_folder():
    assert indexed('| `a`, `b` | x | y |\n| `c` | z | w |\n') == {'a', 'b', 'c'}
