"""The relational schema of the Grasp Acquisition Database (§3.4, App. B.3).

The thesis kept "each piece of data corresponding to a single grasping
experiment" in relational MySQL tables (§3.4.1). Ours, in SQLAlchemy Core,
is the same on SQLite and PostgreSQL:

=================  ==========================================================
table              one row per
=================  ==========================================================
experiment         experiment / episode: the §3.4.2 meta data (UTC time
                   stamp, type, description), source, robot, controller and
                   gains, environment id/kwargs/seed, policy, object, outcome
calibration        camera-to-base calibration (B.3 calibration struct)
controller_tick    control cycle at the full rate (B.4.2 feedback packet)
tracking_frame     tracking frame (B.3 trackData: frameUpdated, rawMarkers)
trackable          trackable object of an experiment (name, m_b)
trackable_sample   trackable in a frame (tpos, tqtr, m_a, m_e, m_err)
hand_sample        BarrettHand sample (finger positions, strain, command)
env_step           Gymnasium step (action, reward, flags, observation)
grasp_contact      hand–object contact at an instant (position, normal, force,
                   link, friction; the object's centre and size then; how
                   well each is known)
experiment_note    a person's note on an experiment (the website, ``wam db``)
study              a grasp study: a grid of episodes run by ``wam experiment
                   run`` (its name and spec); each of its episodes names it
                   (``experiment.study``, its uuid) and its cell of the grid
gad_schema_version applied schema version (see :mod:`wam_gad.migrations`)
=================  ==========================================================

Per-tick data is one row per tick with one DOUBLE column per joint
(``q1 .. q7``, ``qd1 ..``, ``wdes1 .. wdes6`` ...; columns past the arm's
``dof`` and its Cartesian width stay NULL). Measured on this machine (``scripts/bench_db.py``), this
inserts as fast as packing each vector into a float64 BLOB (about 10^5 rows/s
on SQLite through the DB-API's ``executemany``) and, unlike a BLOB or a
per-batch columnar chunk (3x faster to insert, but opaque to SQL), leaves
every value queryable in plain SQL on both backends, e.g.
``SELECT t, q2, qdes2 FROM controller_tick WHERE experiment_id = 7``.
NULL in a float column reads back as NaN (SQLite stores a NaN as NULL).

Indexes serve the queries the thesis names (§3.4.1): all successful grasps
of an object (``experiment(object, outcome)``), finger velocities against
arm pose (``hand_sample(experiment_id, t)`` joined to
``controller_tick(experiment_id, t)``), and episodes by policy or date
(``experiment(policy, created_at)``, ``experiment(created_at)``).

Small arrays that are not queried value by value (marker sets, calibration
matrices) are BLOBs: tick-rate marker arrays as raw little-endian float64
(their shape is given by a count column), metadata arrays as ``.npy``.
"""

from __future__ import annotations

import sqlalchemy as sa

from .records import CARTESIAN_WIDTH, FINGERS, MAX_JOINTS, STRAIN_GAUGES, Outcome, Source, cartesian_width

LATEST_VERSION = 7

# BIGINT primary keys on PostgreSQL; SQLite needs INTEGER to alias the rowid
# (autoincrement).
Id = sa.BigInteger().with_variant(sa.Integer(), "sqlite")
Time = sa.DateTime(timezone=True)

JOINT_VECTORS = ("q", "qd", "qdes", "qddes", "tau")
CARTESIAN_VECTORS = ("wdes", "wddes")


def joint_columns(vector: str, n: int = MAX_JOINTS) -> list[str]:
    """Column names of a per-joint vector: q -> q1 .. qn (joint numbers as in the thesis)."""
    return [f"{vector}{j + 1}" for j in range(n)]


def tick_value_columns(n: int) -> list[str]:
    """The float columns of ``controller_tick`` that an n-joint arm fills, in
    the order q, qd, qdes, qddes, tau, wdes, wddes (its Cartesian set point's
    width, :func:`~wam_gad.records.cartesian_width`)."""
    cols = [c for v in JOINT_VECTORS for c in joint_columns(v, n)]
    return cols + [c for v in CARTESIAN_VECTORS for c in joint_columns(v, cartesian_width(n))]


# a contact's values: position, normal (into the object), force on the object, friction and
# torsional friction, the object's centre of mass and maximum radius at that instant
CONTACT_COLUMNS = ("px", "py", "pz", "nx", "ny", "nz", "fx", "fy", "fz", "friction", "torsion", "cx", "cy", "cz",
                   "length")
# how well each contact is known (m, rad, N; 0: MuJoCo's, exact; NULL: not estimated)
CONTACT_SD_COLUMNS = ("position_sd", "normal_sd", "force_sd")
GRASP_COLUMNS = ("n_contacts", "grasp_t", "grasp_epsilon", "grasp_volume", "grasp_summary")

HAND_COLUMNS = ([f"p{j + 1}" for j in range(FINGERS)] + [f"v{j + 1}" for j in range(FINGERS)]
                + [f"s{j + 1}" for j in range(STRAIN_GAUGES)])


def _values(enum) -> str:
    return ", ".join(f"'{m.value}'" for m in enum)


def build_metadata(version: int = LATEST_VERSION) -> sa.MetaData:
    """The schema as it is at ``version``; migrations upgrade from one to the
    next and the tests check that an upgraded database equals a new one."""
    if not 1 <= version <= LATEST_VERSION:
        raise ValueError(f"schema version must be 1..{LATEST_VERSION}, got {version}")
    md = sa.MetaData()

    sa.Table(
        "gad_schema_version", md,
        sa.Column("version", sa.Integer, primary_key=True, autoincrement=False),
        sa.Column("applied_at", Time, nullable=False),
        sa.Column("description", sa.Text, nullable=False),
    )

    sa.Table(
        "calibration", md,
        sa.Column("id", Id, primary_key=True, autoincrement=True),
        sa.Column("uuid", sa.String(32), nullable=False, unique=True),
        sa.Column("created_at", Time, nullable=False),
        sa.Column("t_cam_base", sa.LargeBinary, nullable=False),   # Tcamwam, .npy (4, 4)
        sa.Column("err_mean", sa.Double, nullable=False),          # errmean (m)
        sa.Column("err_max", sa.Double, nullable=False),           # errmax (m)
        sa.Column("residual", sa.LargeBinary, nullable=False),     # f(x) at the solution, .npy
        sa.Column("q", sa.LargeBinary, nullable=False),            # joint configurations, .npy
        sa.Column("p_cam", sa.LargeBinary, nullable=False),        # pcam, .npy
        sa.Column("tracked_markers", sa.LargeBinary, nullable=False),
        sa.Column("marker3", sa.LargeBinary, nullable=False),
        sa.Column("marker_failures", sa.Integer, nullable=False),
        sa.Column("procedure", sa.JSON, nullable=False),           # stage, step, waitStart ...
    )

    exp_cols = [
        sa.Column("id", Id, primary_key=True, autoincrement=True),
        sa.Column("uuid", sa.String(32), nullable=False, unique=True),
        sa.Column("created_at", Time, nullable=False),             # UTC time stamp (§3.4.2)
        sa.Column("ended_at", Time),
        sa.Column("last_flush_at", Time),
        sa.Column("experiment_type", sa.String(64), nullable=False),
        sa.Column("description", sa.Text, nullable=False),
        sa.Column("source", sa.String(8), nullable=False),
        sa.Column("robot", sa.String(32)),
        sa.Column("dof", sa.Integer),
        sa.Column("with_hand", sa.Boolean),
        sa.Column("robot_config", sa.JSON, nullable=False),
        sa.Column("controller", sa.String(64)),
        sa.Column("gains", sa.JSON, nullable=False),
        sa.Column("control_rate_hz", sa.Double),
        sa.Column("env_id", sa.String(128)),
        sa.Column("env_module", sa.String(128)),
        sa.Column("env_kwargs", sa.JSON, nullable=False),
        sa.Column("seed", sa.BigInteger),
        sa.Column("reset_options", sa.JSON),
        sa.Column("policy", sa.String(128)),
        sa.Column("object", sa.String(128)),
        sa.Column("outcome", sa.String(16), nullable=False, server_default=Outcome.INCOMPLETE.value),
        sa.Column("handedness", sa.String(8), nullable=False),
        sa.Column("calibration_id", Id, sa.ForeignKey("calibration.id", ondelete="SET NULL")),
        sa.Column("initial_observation", sa.LargeBinary),
        sa.Column("extra", sa.JSON, nullable=False),
        sa.Column("n_ticks", sa.BigInteger, nullable=False, server_default="0"),
        sa.Column("n_tracking", sa.BigInteger, nullable=False, server_default="0"),
        sa.Column("n_hand", sa.BigInteger, nullable=False, server_default="0"),
        sa.Column("n_steps", sa.BigInteger, nullable=False, server_default="0"),
        sa.CheckConstraint(f"outcome IN ({_values(Outcome)})", name="ck_experiment_outcome"),
        sa.CheckConstraint(f"source IN ({_values(Source)})", name="ck_experiment_source"),
        sa.Index("ix_experiment_object_outcome", "object", "outcome"),
        sa.Index("ix_experiment_policy_created", "policy", "created_at"),
        sa.Index("ix_experiment_created", "created_at"),
        sa.Index("ix_experiment_type_created", "experiment_type", "created_at"),
    ]
    if version >= 2:
        exp_cols.append(sa.Column("replay_of", Id, sa.ForeignKey("experiment.id", ondelete="SET NULL")))
        exp_cols.append(sa.Index("ix_experiment_replay_of", "replay_of"))
    if version >= 4:
        # the grasp at the hold (wam_gad.analysis.grasp): contacts stored, the hold's time, ε, volume, summary
        exp_cols += [sa.Column("n_contacts", sa.BigInteger, nullable=False, server_default="0"),
                     sa.Column("grasp_t", sa.Double), sa.Column("grasp_epsilon", sa.Double),
                     sa.Column("grasp_volume", sa.Double), sa.Column("grasp_summary", sa.JSON),
                     sa.Index("ix_experiment_grasp_epsilon", "grasp_epsilon")]
    if version >= 5:
        # curation (the website, issue 16): labels, excluded from analyses, in the trash since
        exp_cols += [sa.Column("labels", sa.JSON), sa.Column("excluded", sa.Boolean, nullable=False,
                                                             server_default=sa.false()),
                     sa.Column("deleted_at", Time),   # no index: one would draw the listings off created_at's
                     sa.Index("ix_experiment_flush", "last_flush_at")]   # the website's "what changed"
    if version >= 6:
        # grasp studies (issue 18): the study's uuid (not its id: it travels with an imported episode)
        # and the episode's cell of the study's grid
        exp_cols += [sa.Column("study", sa.String(32)), sa.Column("study_cell", sa.JSON),
                     sa.Index("ix_experiment_study", "study")]
    sa.Table("experiment", md, *exp_cols)

    def owner() -> sa.Column:
        return sa.Column("experiment_id", Id, sa.ForeignKey("experiment.id", ondelete="CASCADE"),
                         primary_key=True, autoincrement=False)

    def seq(name: str = "i") -> sa.Column:
        return sa.Column(name, sa.BigInteger, primary_key=True, autoincrement=False)

    sa.Table(
        "controller_tick", md, owner(), seq(),
        sa.Column("t", sa.Double, nullable=False),
        sa.Column("block", sa.BigInteger, nullable=False),
        sa.Column("mode", sa.Integer, nullable=False),
        *[sa.Column(c, sa.Double) for v in JOINT_VECTORS for c in joint_columns(v)],
        # version 3 widened the Cartesian set point from the 4-DOF arm's 4 values to the 7-DOF arm's 6
        *[sa.Column(c, sa.Double) for v in CARTESIAN_VECTORS for c in joint_columns(v, CARTESIAN_WIDTH if version >= 3 else 4)],
        sa.Index("ix_controller_tick_time", "experiment_id", "t"),
    )

    sa.Table(
        "tracking_frame", md, owner(), seq(),
        sa.Column("t", sa.Double, nullable=False),
        sa.Column("frame_updated", sa.Boolean, nullable=False),
        sa.Column("n_raw", sa.Integer, nullable=False),
        sa.Column("raw_markers", sa.LargeBinary, nullable=False),   # (n_raw, 3) <f8
        sa.Index("ix_tracking_frame_time", "experiment_id", "t"),
    )

    sa.Table(
        "trackable", md,
        sa.Column("id", Id, primary_key=True, autoincrement=True),
        sa.Column("experiment_id", Id, sa.ForeignKey("experiment.id", ondelete="CASCADE"), nullable=False),
        sa.Column("name", sa.String(128), nullable=False),
        sa.Column("n_markers", sa.Integer, nullable=False),
        sa.Column("marker_base", sa.LargeBinary, nullable=False),   # m_b (n_markers, 3) <f8
        sa.UniqueConstraint("experiment_id", "name", name="uq_trackable_experiment_name"),
    )

    sa.Table(
        "trackable_sample", md, owner(), seq("frame_i"),
        sa.Column("trackable_id", Id, sa.ForeignKey("trackable.id", ondelete="CASCADE"),
                  primary_key=True, autoincrement=False),
        sa.Column("tracked", sa.Boolean, nullable=False),
        *[sa.Column(c, sa.Double, nullable=False) for c in ("x", "y", "z", "qw", "qx", "qy", "qz")],
        sa.Column("mean_error", sa.Double),                          # mean of m_err (m)
        sa.Column("marker_actual", sa.LargeBinary, nullable=False),    # m_a (n_markers, 3) <f8
        sa.Column("marker_expected", sa.LargeBinary, nullable=False),  # m_e (n_markers, 3) <f8
        sa.Column("marker_error", sa.LargeBinary, nullable=False),     # m_err (n_markers,) <f8
        sa.Index("ix_trackable_sample_trackable", "trackable_id", "frame_i"),
    )

    sa.Table(
        "hand_sample", md, owner(), seq(),
        sa.Column("t", sa.Double, nullable=False),
        *[sa.Column(c, sa.Double) for c in HAND_COLUMNS],
        sa.Column("command", sa.Text),
        sa.Index("ix_hand_sample_time", "experiment_id", "t"),
    )

    sa.Table(
        "env_step", md, owner(), seq(),
        sa.Column("t", sa.Double, nullable=False),
        sa.Column("action", sa.LargeBinary, nullable=False),
        sa.Column("reward", sa.Double, nullable=False),
        sa.Column("terminated", sa.Boolean, nullable=False),
        sa.Column("truncated", sa.Boolean, nullable=False),
        sa.Column("observation", sa.LargeBinary, nullable=False),
    )

    if version >= 4:
        sa.Table(
            "grasp_contact", md, owner(), seq(),
            sa.Column("t", sa.Double, nullable=False),          # the env step's time (env_step.t)
            sa.Column("link", sa.String(64), nullable=False),
            *[sa.Column(c, sa.Double, nullable=False) for c in CONTACT_COLUMNS],
            *[sa.Column(c, sa.Double) for c in (CONTACT_SD_COLUMNS if version >= 7 else ())],
            sa.Index("ix_grasp_contact_time", "experiment_id", "t"),
        )
    if version >= 5:
        sa.Table(
            "experiment_note", md,
            sa.Column("id", Id, primary_key=True, autoincrement=True),
            sa.Column("experiment_id", Id, sa.ForeignKey("experiment.id", ondelete="CASCADE"), nullable=False),
            sa.Column("created_at", Time, nullable=False),
            sa.Column("text", sa.Text, nullable=False),
            sa.Index("ix_experiment_note_experiment", "experiment_id", "created_at"),
        )
    if version >= 6:
        sa.Table(
            "study", md,
            sa.Column("id", Id, primary_key=True, autoincrement=True),
            sa.Column("uuid", sa.String(32), nullable=False, unique=True),
            sa.Column("name", sa.String(128), nullable=False),
            sa.Column("created_at", Time, nullable=False),
            sa.Column("spec", sa.JSON, nullable=False),       # the parsed spec: axes, policies, seeds
            sa.Column("spec_text", sa.Text, nullable=False),  # the TOML as written
        )
    return md


metadata = build_metadata()
T = metadata.tables
experiment = T["experiment"]
calibration = T["calibration"]
controller_tick = T["controller_tick"]
tracking_frame = T["tracking_frame"]
trackable = T["trackable"]
trackable_sample = T["trackable_sample"]
hand_sample = T["hand_sample"]
env_step = T["env_step"]
grasp_contact = T["grasp_contact"]
experiment_note = T["experiment_note"]
study = T["study"]
schema_version = T["gad_schema_version"]
