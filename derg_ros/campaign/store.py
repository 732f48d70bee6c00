"""The campaign's store: one JSONL file of finished runs per setting and cell, appended as
runs finish, read back for a resume (a torn last line is cut off)."""

from __future__ import annotations

import json
import os
from pathlib import Path

from derg_ros.config.provenance import provenance


def runs_file(out: Path, setting: str, cell: tuple[int, int]) -> Path:
    return out / 'runs' / f'{setting}_{cell[0]}_{cell[1]}.jsonl'


def load_finished(path: Path, *, repair: bool = False) -> dict[int, dict]:
    """Finished runs of one setting and cell, by seed. A torn last line (a writer killed
    mid-line, or one still writing) is not a run. With ``repair`` (a campaign about to
    append, and so the only writer) it is also cut off the file, so that rows appended
    later start on a line of their own; without it the file is only read, so that a
    report can tabulate a store while its campaign runs."""
    done = {}
    if path.exists():
        text = path.read_text()
        if text and not text.endswith('\n'):
            text = text[:text.rfind('\n') + 1]
            if repair:
                path.write_text(text)
        for line in text.splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            done[row['seed']] = row
    return done


def append_rows(path: Path, rows: list[dict]) -> None:
    """Append finished runs to a store file, one JSON line each, synced to disk (a killed
    campaign keeps every job that finished)."""
    with path.open('a') as fh:
        for row in rows:
            fh.write(json.dumps(row) + '\n')
        fh.flush()
        os.fsync(fh.fileno())


def write_params(path: Path, stamp: dict, sessions: list[dict]) -> None:
    """``params.json``: the campaign's stamp and, per start or resume, where the runs came
    from (:func:`~derg_ros.config.provenance.provenance`, ``sims``, ``jobs`` and its wall time,
    None while it runs or if it was killed). Written whole, then renamed."""
    tmp = path.with_suffix('.json.tmp')
    tmp.write_text(json.dumps({**stamp, 'sessions': sessions}, indent=2))
    tmp.replace(path)


def start_session(out: Path, stamp: dict, *, sims: int, jobs: int,
                  argv: list[str] | None, hint: str,
                  scheduler: str | None = None) -> list[dict]:
    """Open (or resume) a campaign in ``out``: refuse a store whose ``params.json`` holds
    another stamp (``hint`` says what to do), append this session's provenance (with the
    Dask ``scheduler`` it ran on, None for a local cluster) and write the file; returns the
    sessions (the last one is this)."""
    (out / 'runs').mkdir(parents=True, exist_ok=True)
    path = out / 'params.json'
    old = json.loads(path.read_text()) if path.exists() else None
    if old is not None and {k: old.get(k) for k in stamp} != stamp:
        found = {k: old.get(k) for k in stamp}
        raise ValueError(f'{out} holds runs made with {found}, not {stamp}; {hint}')
    sessions = (old or {}).get('sessions', [])
    sessions.append({**provenance(argv=argv), 'sims': sims, 'jobs': jobs,
                     'scheduler': scheduler, 'wall_time_s': None})
    write_params(path, stamp, sessions)
    return sessions
