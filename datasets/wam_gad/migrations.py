"""Schema versions and the migrations between them.

A minimal runner of our own rather than Alembic: the history is one linear
list, each step a short function of a SQLAlchemy connection, and the runner
is about fifty lines. Alembic would add a dependency, an ``alembic.ini`` and
an ``env.py`` to ship inside a wheel, and answers a database from a newer
release with "Can't locate revision" instead of saying which version it
found and which this code supports. What Alembic's autogenerate checks for
us — that migrations and the model agree — is a test here
(``test_db_schema.py`` upgrades a version-1 database and compares it,
table by table, column by column, index by index, with a new one).

Rules:

* A new database is created from :func:`wam_gad.schema.build_metadata` at
  the latest version and stamped with it.
* An older one is upgraded step by step, each step and its stamp in the same
  transaction, so an interrupted upgrade leaves a consistent older version.
* A newer one is refused with :class:`~wam_gad.errors.SchemaVersionError`
  before anything is written.
* Concurrent openers serialise: SQLite by ``BEGIN IMMEDIATE`` (the write
  lock), PostgreSQL by a transaction-scoped advisory lock.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import sqlalchemy as sa

from .errors import DatabaseError, NotAGraspDatabaseError, SchemaVersionError
from .records import utc_now
from .schema import LATEST_VERSION, build_metadata

VERSION_TABLE = "gad_schema_version"
_PG_LOCK_KEY = 0x6761645F736368  # "gad_sch": one advisory lock for all openers


@dataclass(frozen=True)
class Migration:
    version: int  #: the version this step produces
    description: str
    upgrade: Callable[[sa.Connection], None]


def _v2_replay_of(conn: sa.Connection) -> None:
    # Replay lineage: a re-simulated episode points at the one it replays.
    # (SQLite's ALTER TABLE accepts a REFERENCES clause on a NULL column.)
    id_type = "INTEGER" if conn.dialect.name == "sqlite" else "BIGINT"
    conn.exec_driver_sql(f"ALTER TABLE experiment ADD COLUMN replay_of {id_type} "
                         f"REFERENCES experiment (id) ON DELETE SET NULL")
    conn.exec_driver_sql("CREATE INDEX ix_experiment_replay_of ON experiment (replay_of)")


def _v3_cartesian_pose(conn: sa.Connection) -> None:
    # The 7-DOF arm's Cartesian set point is a full pose: 6 values, not the 4-DOF arm's 4.
    double = sa.Double().compile(dialect=conn.dialect)
    for v in ("wdes", "wddes"):
        for j in (5, 6):
            conn.exec_driver_sql(f"ALTER TABLE controller_tick ADD COLUMN {v}{j} {double}")


def _v4_grasp_contacts(conn: sa.Connection) -> None:
    # The hand's contacts with the object, and each episode's grasp at the hold (issue 18).
    build_metadata(4).tables["grasp_contact"].create(conn)
    double, json = sa.Double().compile(dialect=conn.dialect), sa.JSON().compile(dialect=conn.dialect)
    conn.exec_driver_sql("ALTER TABLE experiment ADD COLUMN n_contacts BIGINT NOT NULL DEFAULT 0")
    for name in ("grasp_t", "grasp_epsilon", "grasp_volume"):
        conn.exec_driver_sql(f"ALTER TABLE experiment ADD COLUMN {name} {double}")
    conn.exec_driver_sql(f"ALTER TABLE experiment ADD COLUMN grasp_summary {json}")
    conn.exec_driver_sql("CREATE INDEX ix_experiment_grasp_epsilon ON experiment (grasp_epsilon)")


def _v5_curation(conn: sa.Connection) -> None:
    # Curation from the website (issue 16): notes, labels, excluded, the trash.
    build_metadata(5).tables["experiment_note"].create(conn)
    json, time = sa.JSON().compile(dialect=conn.dialect), sa.DateTime(timezone=True).compile(dialect=conn.dialect)
    false = sa.false().compile(dialect=conn.dialect)
    conn.exec_driver_sql(f"ALTER TABLE experiment ADD COLUMN labels {json}")
    conn.exec_driver_sql(f"ALTER TABLE experiment ADD COLUMN excluded BOOLEAN NOT NULL DEFAULT {false}")
    conn.exec_driver_sql(f"ALTER TABLE experiment ADD COLUMN deleted_at {time}")
    conn.exec_driver_sql("CREATE INDEX ix_experiment_flush ON experiment (last_flush_at)")


def _v6_studies(conn: sa.Connection) -> None:
    # Grasp studies (issue 18): the study table; each episode's study (uuid) and cell of its grid.
    build_metadata(6).tables["study"].create(conn)
    json = sa.JSON().compile(dialect=conn.dialect)
    conn.exec_driver_sql("ALTER TABLE experiment ADD COLUMN study VARCHAR(32)")
    conn.exec_driver_sql(f"ALTER TABLE experiment ADD COLUMN study_cell {json}")
    conn.exec_driver_sql("CREATE INDEX ix_experiment_study ON experiment (study)")


def _v7_contact_uncertainty(conn: sa.Connection) -> None:
    # How well each contact is known (issue 18): the real path's are estimated. Every earlier
    # contact is MuJoCo's (the real path recorded none), exact in its model: 0.
    double = sa.Double().compile(dialect=conn.dialect)
    for name in ("position_sd", "normal_sd", "force_sd"):
        conn.exec_driver_sql(f"ALTER TABLE grasp_contact ADD COLUMN {name} {double}")
    conn.exec_driver_sql("UPDATE grasp_contact SET position_sd = 0, normal_sd = 0, force_sd = 0")


MIGRATIONS: tuple[Migration, ...] = (
    Migration(2, "experiment.replay_of: lineage of re-simulated episodes", _v2_replay_of),
    Migration(3, "controller_tick.wdes5-6, wddes5-6: the 7-DOF arm's Cartesian set point", _v3_cartesian_pose),
    Migration(4, "grasp_contact, experiment.n_contacts and grasp_*: the hand's contacts and the grasp at the hold",
              _v4_grasp_contacts),
    Migration(5, "experiment_note, experiment.labels, excluded and deleted_at: curation and the trash",
              _v5_curation),
    Migration(6, "study, experiment.study and study_cell: grasp studies (wam experiment run)", _v6_studies),
    Migration(7, "grasp_contact.position_sd, normal_sd, force_sd: how well each contact is known",
              _v7_contact_uncertainty),
)
assert [m.version for m in MIGRATIONS] == list(range(2, LATEST_VERSION + 1))

# Tables whose presence (without the version table) means the database was
# written by something else with the same names; we do not touch it.
_OUR_TABLES = set(build_metadata().tables)


def current_version(conn: sa.Connection) -> int | None:
    """The schema version stamped in the database, or None if unstamped."""
    if not sa.inspect(conn).has_table(VERSION_TABLE):
        return None
    v = conn.exec_driver_sql(f"SELECT MAX(version) FROM {VERSION_TABLE}").scalar()
    return None if v is None else int(v)


def _stamp(conn: sa.Connection, version: int, description: str) -> None:
    conn.execute(build_metadata().tables[VERSION_TABLE].insert(),
                 {"version": version, "applied_at": utc_now(), "description": description})


def ensure_schema(engine: sa.Engine, *, url: str, create: bool = True, migrate: bool = True,
                  read_only: bool = False, target: int = LATEST_VERSION) -> int:
    """Create, check or upgrade the schema; returns the version now in place.

    Raises :class:`SchemaVersionError` for a newer database and
    :class:`NotAGraspDatabaseError` for a database holding some of our table
    names without a version stamp (or none at all when ``create`` is False).
    ``read_only`` only checks, in a read transaction (no write lock taken).
    """
    if read_only:
        create = migrate = False
    with engine.connect().execution_options(gad_write=not read_only) as conn:
        with conn.begin():
            if conn.dialect.name == "postgresql" and not read_only:
                conn.exec_driver_sql(f"SELECT pg_advisory_xact_lock({_PG_LOCK_KEY})")
            found = current_version(conn)
            if found is None:
                present = set(sa.inspect(conn).get_table_names()) & _OUR_TABLES
                if present:
                    raise NotAGraspDatabaseError(
                        f"tables {sorted(present)} exist but no {VERSION_TABLE} stamp: "
                        "not a grasp database (or one damaged by hand)", url=url)
                if not create:
                    raise NotAGraspDatabaseError("an empty database, not yet a grasp database (create one with "
                                                 "`wam db init URL`)", url=url)
                build_metadata(target).create_all(conn)
                _stamp(conn, target, f"created at version {target}")
                return target
            if found > LATEST_VERSION:
                raise SchemaVersionError(found, LATEST_VERSION, url=url)
            if found < target and not migrate:
                raise DatabaseError(
                    f"database schema version {found} is older than {target}; "
                    "open it with migrate=True (or `wam db migrate`) to upgrade", url=url)
    version = found
    for step in MIGRATIONS:
        if version < step.version <= target:
            with engine.connect().execution_options(gad_write=True) as conn, conn.begin():
                if conn.dialect.name == "postgresql":
                    conn.exec_driver_sql(f"SELECT pg_advisory_xact_lock({_PG_LOCK_KEY})")
                # another process may have done this step while we waited for the lock
                if current_version(conn) >= step.version:
                    version = step.version
                    continue
                step.upgrade(conn)
                _stamp(conn, step.version, step.description)
                version = step.version
    return version
