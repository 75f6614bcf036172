"""A campaign's folder: ``results.csv`` (a row appended, flushed and fsynced as each flight
finishes, so a killed campaign loses at most the flights in the air), ``campaign.json`` (its
options, checked on ``--resume``), ``failures/<id>/`` and, at the end, ``summary.json`` and the
plots (:mod:`tunnel_bringup.campaign_stats`)."""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Any

from tunnel_bringup.campaign_flight import COLUMNS, RunOutcome, encode_cell
from tunnel_common.errors import InputError

RESULTS = "results.csv"
OPTIONS = "campaign.json"
FAILURES = "failures"


def _line(row: dict[str, Any]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([encode_cell(row.get(c)) for c in COLUMNS])
    return buf.getvalue()


class CampaignFolder:
    """DIR of ``tunnelnav campaign --out DIR``."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.results = self.root / RESULTS

    def open(self, options: dict[str, Any], resume: bool) -> set[str]:
        """Create the folder (or, with ``resume``, take up the campaign in it); returns the ids of the
        runs already recorded. A folder holding a campaign needs ``resume`` and the same options."""
        opts_path = self.root / OPTIONS
        if self.results.exists() and not resume:
            raise InputError(f"{self.root} already holds a campaign: pass --resume to finish it, or another --out")
        if resume and opts_path.exists():
            before = json.loads(opts_path.read_text())
            if before != json.loads(json.dumps(options)):
                diff = sorted(k for k in set(before) | set(options) if before.get(k) != options.get(k))
                raise InputError(f"{self.root} was started with other options ({', '.join(diff)} differ): "
                                 f"resume it with the same options")
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = opts_path.with_suffix(".json.partial")
        tmp.write_text(json.dumps(options, indent=2) + "\n")
        tmp.replace(opts_path)
        if not self.results.exists():
            self.results.write_text(",".join(COLUMNS) + "\n")
            return set()
        self._drop_torn_line()
        return {r["run_id"] for r in self.read_rows()}

    def _drop_torn_line(self) -> None:
        """A campaign killed while appending may leave half a line: cut it (the run is flown again)."""
        data = self.results.read_bytes()
        if data and not data.endswith(b"\n"):
            with open(self.results, "r+b") as f:
                f.truncate(data.rfind(b"\n") + 1)

    def append(self, outcome: RunOutcome) -> None:
        """The run's row (and its failure folder, written first, so a recorded failure has one)."""
        if outcome.files:
            folder = self.root / FAILURES / outcome.row["run_id"]
            folder.mkdir(parents=True, exist_ok=True)
            for name, data in outcome.files.items():
                (folder / name).write_bytes(data)
        with open(self.results, "a") as f:
            f.write(_line(outcome.row))
            f.flush()
            os.fsync(f.fileno())

    def all_rows(self) -> list[dict[str, str]]:
        """Every recorded row (strings), as in the file."""
        with open(self.results, newline="") as f:
            rows = list(csv.DictReader(f))
        if rows and list(rows[0]) != list(COLUMNS):
            raise InputError(f"{self.results} has other columns than this version writes: start a new --out")
        return rows

    def read_rows(self) -> list[dict[str, str]]:
        """The recorded rows, one per run id (the last if a run was recorded twice)."""
        return list({r["run_id"]: r for r in self.all_rows()}.values())

    def sort(self) -> None:
        """Rewrite results.csv in run order (the campaign's end; appended in finishing order)."""
        rows = sorted(self.all_rows(), key=lambda r: r["run_id"])
        tmp = self.results.with_suffix(".csv.partial")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(COLUMNS), lineterminator="\n")
            w.writeheader()
            w.writerows(rows)
        tmp.replace(self.results)
