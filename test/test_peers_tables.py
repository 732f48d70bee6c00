"""scripts/peers_tables.py: the Markdown tables of docs/peers.md come from the committed
table2.json files, and the page holds them as printed."""

from __future__ import annotations

import json

from conftest import ROOT, load_script


def _script():
    return load_script('scripts/peers_tables.py')


def test_the_tables_are_the_results_and_docs_peers_holds_them():
    tables = _script()
    results = ROOT / 'results' / 'peers'
    table2 = tables.table2_tables(results=results)
    sweep = tables.gamma_sweep_tables(results=results)
    # a row read back against its source: cbf_si at gamma = 5, C (wall) per cell
    source = json.loads((results / 'table2_full' / 'table2.json').read_text())['table']
    row = next(r for r in table2.splitlines() if r.startswith('| cbf_si, γ = 5 |'))
    assert row.split(' | ')[1:] == [
        f"{source['cbf_si'][c]['C']} ({source['cbf_si'][c]['C_wall']})"
        if source['cbf_si'][c]['C'] else '0' for c in tables.CELLS[:-1]] + [
        f"{source['cbf_si']['34,34']['C']} ({source['cbf_si']['34,34']['C_wall']}) |"]
    assert sweep.count('| 0.5 |') == 2
    page = (ROOT / 'docs' / 'peers.md').read_text()
    for block in (table2, sweep):
        for line in block.splitlines():
            assert line in page, f'docs/peers.md lacks: {line}'
