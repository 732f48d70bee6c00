"""docs/cli.md is what the command lines' parsers say (scripts/cli_doc.py), so a new or
changed option cannot be missing from it."""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def cli_doc():
    spec = importlib.util.spec_from_file_location('cli_doc', ROOT / 'scripts' / 'cli_doc.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_docs_cli_md_is_the_parsers_page():
    assert (ROOT / 'docs' / 'cli.md').read_text() == cli_doc().page(), \
        'docs/cli.md differs from the parsers: run .venv/bin/python scripts/cli_doc.py'


def test_the_page_has_every_option_of_every_tool():
    """Every option string of every parser is on the page, in its tool's section."""
    doc = cli_doc()
    page = doc.page()
    for command, module in doc.TOOLS:
        section = page.split(f'\n## `{command}`\n', 1)[1].split('\n## ', 1)[0]
        parser = importlib.import_module(module).build_parser()
        for action in parser._actions:                    # noqa: SLF001
            if action.help == argparse.SUPPRESS or action.dest == 'help':
                continue
            for option in action.option_strings:
                assert f'`{option}' in section or f', {option}' in section, (command, option)
    for command in ('derg_sim', 'derg_campaign', 'derg_faults'):
        assert '`--filter' in page.split(f'\n## `{command}`\n', 1)[1].split('\n## ', 1)[0]


def test_the_check_fails_on_a_page_that_differs(tmp_path, monkeypatch):
    doc = cli_doc()
    (tmp_path / 'docs').mkdir()
    (tmp_path / 'docs' / 'cli.md').write_text(doc.page().replace('--out', '--output', 1))
    monkeypatch.setattr(doc, 'ROOT', tmp_path)
    assert doc.main(['--check']) == 1
    (tmp_path / 'docs' / 'cli.md').write_text(doc.page())
    assert doc.main(['--check']) == 0
