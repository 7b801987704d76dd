"""An older campaign results file, made by hand as a past version of the store wrote it (for the tests that
open one and check it gains the new columns and keeps its rows)."""

from __future__ import annotations

import sqlite3
from pathlib import Path

from controller.cli.campaign.store import _WALK_COLUMNS


def old_results_file(path: Path, extra_columns: tuple = (), row: dict | None = None) -> None:
    """A schema-1 results file at ``path`` with the walk columns of its time (``_WALK_COLUMNS`` plus
    ``extra_columns``, (name, type) pairs) and one row of ``row``'s values."""
    db = sqlite3.connect(path)
    cols = ", ".join(f"{n} {t}" for n, t in _WALK_COLUMNS + tuple(extra_columns))
    db.execute(f"CREATE TABLE walks (id INTEGER PRIMARY KEY, {cols})")
    db.execute("CREATE TABLE campaigns (id INTEGER PRIMARY KEY, started_at TEXT, finished_at TEXT, command TEXT, "
               "engine TEXT, address TEXT, cpus INTEGER, code_version TEXT, git_describe TEXT, config TEXT, "
               "walks INTEGER, walked INTEGER, failed INTEGER, wall_s REAL, interrupted INTEGER)")
    db.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT)")
    db.execute("INSERT INTO meta VALUES ('schema_version', '1')")
    row = row or {}
    db.execute(f"INSERT INTO walks ({', '.join(row)}) VALUES ({', '.join('?' for _ in row)})", tuple(row.values()))
    db.commit()
    db.close()
