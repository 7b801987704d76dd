"""The results file: ``OUT/results.sqlite``, one row per finished walk, committed the moment it arrives.

Why SQLite and not Parquet: a campaign must lose no finished walk, whenever it stops. SQLite in WAL mode
commits each row as one atomic transaction (``synchronous=FULL``: on disk when the commit returns), so a
Ctrl-C, a crash or a power cut leaves every committed row readable and never a torn one, and it ships with
Python. Parquet files are written whole (a row group at a time, the footer last): appending a row means
rewriting the file or keeping a growing pile of one-row files. For analysis, one query turns the table
into a data frame (``pandas.read_sql("select * from walks", sqlite3.connect(path))``) or Parquet.

Table ``walks``: the grid point (``point_key``, canonical JSON, and its parts as columns), ``config_hash``,
``code_version`` (the three are the key ``--resume`` skips by), ``status`` ("ok"; "error": the walk raised,
``error`` and ``traceback`` say how; "lost": its worker died twice, or ran other code), the headline
figures as columns, ``summary`` (the whole `sim` summary as JSON: every field), wall and CPU seconds, host,
pid, times, attempts, ``sim_command`` (the command that walks the row again, alone). Table ``campaigns``:
one row per invocation (command, engine, walks, walked, failed, wall time, interrupted).

How each walk ended (:func:`walk_ending`), as columns: ``ending`` (one name for every row: ``done``,
``held``, another final phase, or ``error`` for a walk that raised or was lost), ``recovered``, the
grip losses and false losses, recoveries, ``holding_at_end``, ``moved_with_lost_foot_s``; and its
faults (``fault_set``, ``faults``, ``fault_seed``: :mod:`.faults`) and the Ray node that walked it.
A walk to a goal (:func:`goal_columns`, :mod:`.goals`): ``goal`` (its canonical text, waypoints joined by
``;``), ``reached`` (1/0: the world's truth judges), ``goal_error_m``, ``goal_steps``, ``goal_time_s`` and
``path_length_m``; a walk on a terrain file: ``terrain_file`` and ``terrain_sha256`` (of the bytes the walk
read). These columns came after the first files of this schema were written: such a file gains them when it
is opened (its old rows keep NULL there) rather than being refused.
"""

from __future__ import annotations

import datetime
import json
import sqlite3
from pathlib import Path
from typing import Any, Iterable, Mapping

from controller.cli.campaign.grid import WalkJob
from controller.errors import AstroclimbError

RESULTS_FILE = "results.sqlite"
SCHEMA_VERSION = 1
DONE = ("ok", "error")  # statuses --resume skips: the walk ran to a result (a raise is one); "lost" is re-walked

_WALK_COLUMNS: tuple[tuple[str, str], ...] = (
    ("point_key", "TEXT NOT NULL"), ("config_hash", "TEXT NOT NULL"), ("code_version", "TEXT NOT NULL"),
    ("status", "TEXT NOT NULL"), ("campaign_id", "INTEGER"),
    ("planner", "TEXT"), ("terrain_seed", "INTEGER"), ("hurst", "REAL"), ("sigma_m", "REAL"), ("cycles", "INTEGER"),
    ("rate_hz", "REAL"), ("sets", "TEXT"),
    ("error", "TEXT"), ("traceback", "TEXT"), ("attempts", "INTEGER"),
    ("steps_completed", "INTEGER"), ("steps_requested", "INTEGER"), ("detachments", "INTEGER"),
    ("adrift", "INTEGER"), ("max_contact_force_n", "REAL"), ("min_gia_margin", "REAL"), ("speed_m_s", "REAL"),
    ("distance_m", "REAL"), ("final_phase", "TEXT"), ("hold_reason", "TEXT"), ("holding_force_n", "REAL"),
    ("wall_s", "REAL"), ("cpu_s", "REAL"), ("host", "TEXT"), ("pid", "INTEGER"), ("started_at", "TEXT"),
    ("finished_at", "TEXT"), ("worker_code_version", "TEXT"), ("git_describe", "TEXT"),
    ("config_path", "TEXT"), ("sim_command", "TEXT"), ("summary", "TEXT"),
)
# added to schema version 1 later (the fault axis, how a walk ended, goals and terrain files): a file without them gains them on open
_ADDED_WALK_COLUMNS: tuple[tuple[str, str], ...] = (
    ("fault_set", "TEXT"), ("faults", "TEXT"), ("fault_seed", "INTEGER"),
    ("ending", "TEXT"), ("recovered", "INTEGER"), ("holding_at_end", "INTEGER"), ("grip_losses", "INTEGER"),
    ("false_losses", "INTEGER"), ("recoveries", "INTEGER"), ("recoveries_failed", "INTEGER"),
    ("moved_with_lost_foot_s", "REAL"), ("node_id", "TEXT"),
    ("goal", "TEXT"), ("reached", "INTEGER"), ("goal_error_m", "REAL"), ("goal_steps", "INTEGER"),
    ("goal_time_s", "REAL"), ("path_length_m", "REAL"), ("terrain_file", "TEXT"), ("terrain_sha256", "TEXT"),
)
# a walk's ending: these two by name, any other final phase as itself (fault, estop, ...)
ENDING_OF_PHASE = {"done": "done", "hold": "held"}
ERROR_ENDING = "error"  # status "error" (the walk raised) or "lost" (its worker died): the row's error names it
_CAMPAIGN_COLUMNS: tuple[tuple[str, str], ...] = (
    ("started_at", "TEXT"), ("finished_at", "TEXT"), ("command", "TEXT"), ("engine", "TEXT"), ("address", "TEXT"),
    ("cpus", "INTEGER"), ("code_version", "TEXT"), ("git_describe", "TEXT"), ("config", "TEXT"),
    ("walks", "INTEGER"), ("walked", "INTEGER"), ("failed", "INTEGER"), ("wall_s", "REAL"),
    ("interrupted", "INTEGER"),
)


class StoreError(AstroclimbError):
    """The results file cannot be opened, is not one, or is damaged."""


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def _count(value: Any) -> int | None:
    return len(value) if isinstance(value, (list, tuple)) else None


def walk_ending(status: str, summary: Mapping[str, Any] | None) -> dict[str, Any]:
    """How a walk ended, from its status and `sim` summary: the row's ending columns.

    - ``ending``: ``error`` for a walk without a summary (it raised, or its worker died: ``error`` names
      why); else ``done``, ``held`` (ended in HOLD) or the final phase's own name (``fault``, ...).
    - ``recovered``: 1 when the world took at least one hold (a detachment) and the walk still ended
      done with four feet held; 0 when it did not; None without a summary.
    - ``grip_losses``: the losses the controller reported; ``false_losses``: those the world never
      caused (``detected_after_s`` None: no detachment of that limb at or before the loss).
    - ``recoveries`` / ``recoveries_failed``: the recovery records, and those not ok.
    - ``holding_at_end``: the feet the world held at the end; ``moved_with_lost_foot_s``: the summary's
      own figure (None when the summary has no such key).

    A summary from older code (or a stand-in walk) may lack any key: its column is None, never an error.
    """
    s = summary if isinstance(summary, Mapping) else None
    if status != "ok" or s is None:
        return {"ending": ERROR_ENDING, "recovered": None, "holding_at_end": None, "grip_losses": None,
                "false_losses": None, "recoveries": None, "recoveries_failed": None, "moved_with_lost_foot_s": None}
    phase = s.get("final_phase")
    ending = ENDING_OF_PHASE.get(phase, str(phase) if phase else "unknown")
    losses = s.get("grip_losses")
    losses = [x for x in losses if isinstance(x, Mapping)] if isinstance(losses, (list, tuple)) else None
    recoveries = s.get("recoveries")
    recoveries = [x for x in recoveries if isinstance(x, Mapping)] if isinstance(recoveries, (list, tuple)) else None
    holding = s.get("holding_at_end")
    holding = int(holding) if isinstance(holding, (int, float)) and not isinstance(holding, bool) else None
    detached = _count(s.get("detachments"))
    recovered = None if detached is None else int(detached > 0 and ending == "done" and holding in (None, 4))
    moved = s.get("moved_with_lost_foot_s")
    return {"ending": ending, "recovered": recovered, "holding_at_end": holding,
            "grip_losses": None if losses is None else len(losses),
            "false_losses": None if losses is None else sum(1 for x in losses if x.get("detected_after_s") is None),
            "recoveries": None if recoveries is None else len(recoveries),
            "recoveries_failed": None if recoveries is None else sum(1 for r in recoveries if not r.get("ok")),
            "moved_with_lost_foot_s": float(moved) if isinstance(moved, (int, float)) and not isinstance(moved, bool)
            else None}


def goal_columns(point: Mapping[str, Any], summary: Mapping[str, Any] | None) -> dict[str, Any]:
    """A walk's goal and terrain-file columns, from its grid point and `sim` summary.

    ``goal``: the point's goal (else the summary's ``goal.target`` as the same canonical text); the figures
    from the summary's ``goal`` block (None without one: a walk that raised, or no goal). ``terrain_file``
    and ``terrain_sha256``: the summary's ``terrain.provenance`` (what the walk read), else the point's."""
    from controller.cli.campaign.goals import finite, goal_label

    s = summary if isinstance(summary, Mapping) else {}
    g = s.get("goal") if isinstance(s.get("goal"), Mapping) else None
    terrain = s.get("terrain") if isinstance(s.get("terrain"), Mapping) else {}
    prov = terrain.get("provenance") if terrain.get("source") == "file" and isinstance(terrain.get("provenance"),
                                                                                       Mapping) else {}
    steps = None if g is None else g.get("steps")
    return {"goal": point.get("goal") or (goal_label(g.get("target")) if g is not None else None),
            "reached": None if g is None or "reached" not in g else int(bool(g["reached"])),
            "goal_error_m": None if g is None else finite(g.get("error_m")),
            "goal_steps": int(steps) if isinstance(steps, (int, float)) and not isinstance(steps, bool) else None,
            "goal_time_s": None if g is None else finite(g.get("time_s")),
            "path_length_m": None if g is None else finite(g.get("path_length_m")),
            "terrain_file": point.get("terrain_file") or prov.get("path"),
            "terrain_sha256": prov.get("sha256") or point.get("terrain_sha256")}


class Store:
    """The results file of one ``--out`` folder (created if missing).

    An existing file is checked before anything is written to it: a SQLite file of another program
    (tables but no astroclimb schema version), a results file of another schema version, or a damaged
    file (garbage bytes, a malformed page) is a :class:`StoreError` naming the file and what is wrong,
    and the file is left as it was. ``create=False`` (``--redraw``) also refuses a file that holds no
    results tables. A query that meets damage later is a StoreError too, never a raw sqlite3 error.
    """

    def __init__(self, path: Path, *, create: bool = True) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            raise StoreError(f"{self.path}: a folder, not a results file")
        if not create and not self.path.exists():
            raise StoreError(f"{self.path}: no results file here (a campaign's --out folder holds {RESULTS_FILE})")
        try:
            self.db = sqlite3.connect(self.path, isolation_level=None)  # autocommit: each statement commits
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: cannot open the results file ({exc})") from None
        try:
            self.db.row_factory = sqlite3.Row
            self.db.execute("PRAGMA busy_timeout=10000")
            tables = {r[0] for r in self.db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            if tables:
                self._check_existing(tables)  # before any write: a file that is not ours stays untouched
            elif not create:
                raise StoreError(f"{self.path}: holds no results (an empty database: no campaign wrote to it)")
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=FULL")
            cols = ", ".join(f"{n} {t}" for n, t in _WALK_COLUMNS + _ADDED_WALK_COLUMNS)
            self.db.execute(f"CREATE TABLE IF NOT EXISTS walks (id INTEGER PRIMARY KEY, {cols})")
            have = {r[1] for r in self.db.execute("PRAGMA table_info(walks)")}
            for name, kind in _ADDED_WALK_COLUMNS:  # a file of this schema from before these columns
                if name not in have:
                    self.db.execute(f"ALTER TABLE walks ADD COLUMN {name} {kind}")
            self.db.execute("CREATE INDEX IF NOT EXISTS walks_key ON walks (point_key, config_hash, code_version)")
            cols = ", ".join(f"{n} {t}" for n, t in _CAMPAIGN_COLUMNS)
            self.db.execute(f"CREATE TABLE IF NOT EXISTS campaigns (id INTEGER PRIMARY KEY, {cols})")
            self.db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT)")
            self.db.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
        except sqlite3.DatabaseError as exc:
            self.db.close()
            raise self._damaged(exc) from None
        except StoreError:
            self.db.close()
            raise

    def _check_existing(self, tables: set[str]) -> None:
        """Refuse an existing database that is not a results file of this schema, or is damaged."""
        version = None
        if "meta" in tables:
            row = self.db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
            version = row[0] if row else None
        if version is None:
            raise StoreError(f"{self.path}: not a campaign's results file: a SQLite database of something else "
                             f"(tables {', '.join(sorted(tables))}; no astroclimb schema version); it was left as "
                             "it was: choose another --out or move it away")
        if version != str(SCHEMA_VERSION):
            raise StoreError(f"{self.path}: a results file of schema version {version}; this code reads version "
                             f"{SCHEMA_VERSION}: it was left as it was: choose another --out")
        for table, columns in (("walks", _WALK_COLUMNS), ("campaigns", _CAMPAIGN_COLUMNS)):
            have = {r[1] for r in self.db.execute(f"PRAGMA table_info({table})")}
            missing = [n for n, _ in columns if n not in have]
            if missing:
                raise StoreError(f"{self.path}: not a complete results file: table {table} lacks "
                                 f"{', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''}")
        check = [r[0] for r in self.db.execute("PRAGMA quick_check")]
        if check != ["ok"]:
            raise StoreError(f"{self.path}: the results file is damaged ({check[0][:200]}): nothing was written to "
                             f"it; `sqlite3 {self.path} .recover` copies out what is readable")

    def _damaged(self, exc: sqlite3.DatabaseError) -> StoreError:
        """The StoreError for a SQLite error on this file (garbage bytes, a malformed page, a full disk)."""
        if "malformed" in str(exc):
            return StoreError(f"{self.path}: the results file is damaged ({exc}); `sqlite3 {self.path} .recover` "
                              "copies out what is readable")
        return StoreError(f"{self.path}: not a readable results file ({exc})")

    def _sql(self, sql: str, params: Iterable[Any] = ()) -> sqlite3.Cursor:
        try:
            return self.db.execute(sql, tuple(params))
        except sqlite3.DatabaseError as exc:
            raise self._damaged(exc) from None

    def _all(self, sql: str, params: Iterable[Any] = ()) -> list[sqlite3.Row]:
        try:
            return self.db.execute(sql, tuple(params)).fetchall()
        except sqlite3.DatabaseError as exc:
            raise self._damaged(exc) from None

    def close(self) -> None:
        self.db.close()

    # ------------------------------------------------------------------ campaigns
    def begin(self, **fields: Any) -> int:
        fields.setdefault("started_at", _now())
        names = ", ".join(fields)
        cur = self._sql(f"INSERT INTO campaigns ({names}) VALUES ({', '.join('?' * len(fields))})",
                        tuple(fields.values()))
        return int(cur.lastrowid)

    def end(self, campaign_id: int, **fields: Any) -> None:
        fields.setdefault("finished_at", _now())
        sets = ", ".join(f"{k} = ?" for k in fields)
        self._sql(f"UPDATE campaigns SET {sets} WHERE id = ?", (*fields.values(), campaign_id))

    def campaigns(self) -> list[dict[str, Any]]:
        return [dict(r) for r in self._all("SELECT * FROM campaigns ORDER BY id")]

    # ------------------------------------------------------------------ walks
    def count(self) -> int:
        return int(self._all("SELECT count(*) FROM walks")[0][0])

    def done_keys(self) -> set[tuple[str, str, str]]:
        """(point_key, config_hash, code_version) of every walk that ran to a result ("ok" or "error")."""
        rows = self._all(f"SELECT point_key, config_hash, code_version FROM walks "
                         f"WHERE status IN ({', '.join('?' * len(DONE))})", DONE)
        return {(r[0], r[1], r[2]) for r in rows}

    def append(self, job: WalkJob, outcome: dict[str, Any], *, code_version: str, git_describe: str | None,
               campaign_id: int | None) -> dict[str, Any]:
        """Commit one walk's row (one transaction); returns the row as stored."""
        s = outcome.get("summary") or {}
        p = job.point
        row: dict[str, Any] = {
            "point_key": job.point_key, "config_hash": job.config_hash, "code_version": code_version,
            "status": outcome["status"], "campaign_id": campaign_id,
            "planner": p["planner"], "terrain_seed": p.get("terrain_seed"), "hurst": p.get("hurst"),
            "sigma_m": p.get("sigma_m"), "cycles": p.get("cycles"), "rate_hz": p.get("rate_hz"), "sets": json.dumps(p.get("sets") or {}),
            "error": outcome.get("error"), "traceback": outcome.get("traceback"), "attempts": outcome.get("attempts"),
            "steps_completed": s.get("steps_completed"), "steps_requested": s.get("steps_requested"),
            "detachments": len(s["detachments"]) if "detachments" in s else None,
            "adrift": None if "adrift" not in s else int(bool(s["adrift"])),
            "max_contact_force_n": s.get("max_contact_force_n"), "min_gia_margin": s.get("min_gia_margin"),
            "speed_m_s": s.get("speed_m_s"), "distance_m": s.get("distance_m"), "final_phase": s.get("final_phase"),
            "hold_reason": s.get("hold_reason"), "holding_force_n": s.get("holding_force_n"),
            "wall_s": outcome.get("wall_s"), "cpu_s": outcome.get("cpu_s"), "host": outcome.get("host"),
            "pid": outcome.get("pid"), "started_at": outcome.get("started_at"),
            "finished_at": outcome.get("finished_at") or _now(),
            "worker_code_version": outcome.get("worker_code_version"), "git_describe": git_describe,
            "config_path": job.config_path, "sim_command": job.sim_command(),
            "summary": json.dumps(s, default=_json_default) if s else None,
            "fault_set": p.get("fault_set") or "none",
            "faults": json.dumps(list(p.get("faults") or [])), "fault_seed": p.get("fault_seed"),
            **walk_ending(outcome["status"], outcome.get("summary")), "node_id": outcome.get("node_id"),
            **goal_columns(p, outcome.get("summary")),
        }
        names = ", ".join(row)
        cur = self._sql(f"INSERT INTO walks ({names}) VALUES ({', '.join('?' * len(row))})", row.values())
        row["id"] = int(cur.lastrowid)
        return row

    def rows(self, keys: Iterable[tuple[str, str, str]] | None = None) -> list[dict[str, Any]]:
        """The newest row of each (point_key, config_hash, code_version) — of ``keys`` only, if given — in
        the order they were walked."""
        rows = [dict(r) for r in self._all(
            "SELECT w.* FROM walks w JOIN (SELECT max(id) AS id FROM walks "
            "GROUP BY point_key, config_hash, code_version) m ON w.id = m.id ORDER BY w.id")]
        if keys is not None:
            wanted = set(keys)
            rows = [r for r in rows if (r["point_key"], r["config_hash"], r["code_version"]) in wanted]
        return rows

    def latest_rows(self) -> list[dict[str, Any]]:
        """The newest row of each (point_key, config_hash), whatever code walked it: what --redraw draws."""
        return [dict(r) for r in self._all(
            "SELECT w.* FROM walks w JOIN (SELECT max(id) AS id FROM walks "
            "GROUP BY point_key, config_hash) m ON w.id = m.id ORDER BY w.id")]


def summary_of(row: dict[str, Any]) -> dict[str, Any] | None:
    """A row's full `sim` summary (None for a failed walk)."""
    return json.loads(row["summary"]) if row.get("summary") else None


def _json_default(value: Any) -> Any:
    """numpy scalars and arrays as Python values, anything else as its string."""
    return value.tolist() if hasattr(value, "tolist") else str(value)
