"""The campaign's store: one JSONL file of finished runs per setting and cell, appended as
runs finish, read back for a resume (a torn last line is cut off)."""

from __future__ import annotations

import json
from pathlib import Path


def runs_file(out: Path, setting: str, cell: tuple[int, int]) -> Path:
    return out / 'runs' / f'{setting}_{cell[0]}_{cell[1]}.jsonl'


def load_finished(path: Path) -> dict[int, dict]:
    """Finished runs of one setting and cell, by seed. A torn last line (a writer killed
    mid-line) is cut off, so that rows appended later start on a line of their own."""
    done = {}
    if path.exists():
        text = path.read_text()
        if text and not text.endswith('\n'):
            text = text[:text.rfind('\n') + 1]
            path.write_text(text)
        for line in text.splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            done[row['seed']] = row
    return done
