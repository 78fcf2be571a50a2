"""Where a bulk import's time goes on PostgreSQL: the service called in this process (no HTTP),
each phase timed on the client, the server backend's CPU seconds read from ``/proc`` (the
server runs on this machine), and the move statement's plan with its key-check triggers.

    PYTHONPATH=. python bench/import_profile.py [--trials 100000] [--repeat 3]
        [--postgres postgresql+psycopg://postgres@127.0.0.1:5432/postgres] [--cprofile FILE]
        [--explain]

Each repeat imports into a fresh database. Printed per repeat: wall seconds, trials/s, client
CPU seconds (this process), server CPU seconds (the backend of the import's connection), and
the client time of each phase. On a loaded machine the CPU seconds inflate far less than the
wall times: compare those, and compare runs made in the same minutes.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import tempfile
import time
import warnings
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import text
from sqlmodel import Session

sys.path.insert(0, str(Path(__file__).resolve().parent))
from service_bench import _database, trial_csv  # noqa: E402

from app.core.db import create_db_engine  # noqa: E402
from app.core.migrate import upgrade  # noqa: E402
from app.core.settings import Settings  # noqa: E402
from app.models import Role  # noqa: E402
from app.services import import_writer, imports, outcomes, seed, users  # noqa: E402

warnings.filterwarnings("ignore", category=DeprecationWarning)
TICK = os.sysconf("SC_CLK_TCK")
PHASES: dict[str, list[float]] = {}  # name: [wall s, server CPU s]
BACKEND: list[int] = []  # the pid of the import's server backend


def backend_cpu(pid: int) -> float:
    """utime + stime of a process, in seconds."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


@contextmanager
def phase(name: str):
    t, cpu = time.perf_counter(), backend_cpu(BACKEND[0])
    try:
        yield
    finally:
        got = PHASES.setdefault(name, [0.0, 0.0])
        got[0] += time.perf_counter() - t
        got[1] += backend_cpu(BACKEND[0]) - cpu


def timed(module, name: str, label: str | None = None) -> None:
    """Wrap ``module.name`` so that its calls add to PHASES[label]."""
    fn = getattr(module, name)

    def wrapper(*args, **kwargs):
        what = label or name
        if name == "_copy":  # which COPY
            what = f"{label}: {args[1].split('(')[0].split(' FROM')[0]}"
        with phase(what):
            return fn(*args, **kwargs)

    setattr(module, name, wrapper)


def instrument() -> None:
    timed(imports, "_validate", "validate (scoring.read_trials_csv)")
    timed(import_writer.TrialRows, "of", "TrialRows.of")
    timed(imports, "_groups")
    timed(outcomes, "frame_outcomes")
    timed(imports, "lock_benchmark")
    timed(imports, "_target_campaigns")
    timed(import_writer, "_copy", "COPY into staging (client build + send + server store)")
    timed(import_writer, "insert_trials", "insert_trials (all)")
    timed(import_writer, "_insert_staged", "  of which the writer")
    timed(outcomes, "add", "outcomes.add (counts + tallies)")
    timed(imports, "commit")


def one_import(admin_url: str, n_trials: int, folder: Path, profile: cProfile.Profile | None,
               explain: bool) -> dict:
    url, drop = _database(admin_url, 0)
    try:
        settings = Settings(data_dir=folder, secret_key="bench", database_url=url)
        upgrade(settings)
        engine = create_db_engine(settings)
        with Session(engine) as db:
            seed.seed_paper(db, with_trials=False)
            admin = users.create_user(db, username="bench", role=Role.admin)
            policies = [p for p, in db.exec(text("SELECT name FROM policy ORDER BY id")).all()]
        body = trial_csv(n_trials, policies)
        with Session(engine) as db:
            db.connection()
            pid = db.execute(text("SELECT pg_backend_pid()")).scalar()
            BACKEND[:] = [pid]
            actor = db.get(type(admin), admin.id)
            PHASES.clear()
            server0, client0 = backend_cpu(pid), time.process_time()
            t = time.perf_counter()
            if profile:
                profile.enable()
            report = imports.import_trials(db, csv_text=body, actor=actor, source="bench")
            if profile:
                profile.disable()
            wall = time.perf_counter() - t
            server = backend_cpu(pid) - server0
            client = time.process_time() - client0
        out = {"trials": report.trials, "wall": wall, "client_cpu": client, "server_cpu": server,
               "phases": dict(PHASES)}
        if explain:
            out["plan"] = explain_move(engine, report.import_id)
        engine.dispose()
        return out
    finally:
        drop()


def explain_move(engine, import_id: int) -> str:
    """The move statements' plans (EXPLAIN ANALYZE, rolled back) on a copy of what was
    imported: its rows staged again under new trial numbers and ids, so that the keys are
    checked as in the import and nothing stays."""
    with engine.connect() as conn:
        conn.execute(text(import_writer._STAGE_TRIALS))
        conn.execute(text(import_writer._STAGE_SCORES))
        conn.execute(text("INSERT INTO import_trial SELECT nextval('trial_id_seq'), campaign_id, "
                          f'"index" + 1000000, grader, initial_condition, block FROM trial '
                          f"WHERE import_id = {import_id} ORDER BY id"))
        conn.execute(text("INSERT INTO import_score SELECT n.id, s.stage, s.score, s.intervention, "
                          "s.rationale FROM stage_score s JOIN trial t ON t.id = s.trial_id JOIN "
                          "import_trial n ON n.campaign_id = t.campaign_id AND "
                          f'n."index" = t."index" + 1000000 WHERE t.import_id = {import_id} '
                          "ORDER BY s.id"))
        plans = []
        for move in (import_writer._MOVE_TRIALS, import_writer._MOVE_SCORES):
            move = move.replace("%(batch)s", str(import_id)).replace("%(now)s", "now()")
            plans += [r[0] for r in conn.exec_driver_sql(
                "EXPLAIN (ANALYZE, BUFFERS, TIMING) " + move).all()]
        conn.rollback()
    return "\n".join(plans)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=100_000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--postgres", default="postgresql+psycopg://postgres@127.0.0.1:5432/postgres")
    parser.add_argument("--cprofile", default=None, help="write the last repeat's cProfile here")
    parser.add_argument("--explain", action="store_true", help="print the moves' EXPLAIN ANALYZE")
    args = parser.parse_args()
    instrument()
    print(f"load average {os.getloadavg()[0]:.1f}", flush=True)
    with tempfile.TemporaryDirectory(prefix="vitaceval-prof-") as tmp:
        for i in range(args.repeat):
            last = i == args.repeat - 1
            prof = cProfile.Profile() if args.cprofile and last else None
            r = one_import(args.postgres, args.trials, Path(tmp) / str(i), prof,
                           args.explain and last)
            print(f"\n{r['trials']:,} trials: {r['wall']:.2f} s wall, "
                  f"{r['trials'] / r['wall']:,.0f} trials/s; CPU s: client {r['client_cpu']:.2f}, "
                  f"server {r['server_cpu']:.2f} (load {os.getloadavg()[0]:.1f})")
            print("     wall  server CPU  (s)")
            for name, (s, cpu) in sorted(r["phases"].items(), key=lambda kv: -kv[1][0]):
                print(f"  {s:7.3f}  {cpu:7.3f}    {name}")
            if "plan" in r:
                print(r["plan"])
            if prof:
                prof.dump_stats(args.cprofile)
                pstats.Stats(prof).sort_stats("cumulative").print_stats(35)


if __name__ == "__main__":
    main()
