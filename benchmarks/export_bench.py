"""Session export figures (run from the repository root: ``python benchmarks/export_bench.py
[--minutes 30] [--json]``): a stored session at 1 kHz (the simulator's samples, stored as the
bridge stores them, SQLite), exported as full-rate CSV, 50 Hz summary CSV and Parquet through
``server.sessions.export``: seconds, MB and MB/s of each, rows/s of the full-rate CSV.
Figures vary with the machine; nothing here asserts a time."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--minutes", type=int, default=30)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    from benchmarks.web_bench import _prepare
    from server.db import Database
    from server.sessions import export, service

    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'export.db'}"
        t = time.perf_counter()
        sid = _prepare(url, patients=1, minutes=args.minutes)
        prepare_s = time.perf_counter() - t
        db = Database(url)
        figures: dict[str, float] = {"prepare_s": round(prepare_s, 1)}
        with db.sessions() as s:
            rows = int(sum(c.size for c in service.iter_chunks(s, sid)))
            figures["rows"] = rows
            for name, run in (
                ("csv", lambda: export.full_rate_csv(s, sid)),
                ("summary_csv", lambda: export.summary_csv(s, sid)),
            ):
                t = time.perf_counter()
                size = sum(len(part) for part in run())
                seconds = time.perf_counter() - t
                figures[f"{name}_s"] = round(seconds, 2)
                figures[f"{name}_MB"] = round(size / 1e6, 1)
                figures[f"{name}_MB_per_s"] = round(size / 1e6 / seconds, 1)
            figures["csv_rows_per_s"] = round(rows / figures["csv_s"])
            t = time.perf_counter()
            data = export.parquet_bytes(s, sid)
            figures["parquet_s"] = round(time.perf_counter() - t, 2)
            figures["parquet_MB"] = round(len(data) / 1e6, 1)
        db.engine.dispose()
    if args.json:
        print(json.dumps(figures))
    else:
        for key, value in figures.items():
            print(f"{key:>22}: {value}")


if __name__ == "__main__":
    main()
