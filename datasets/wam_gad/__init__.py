"""The Grasp Acquisition Database (thesis §3.4): every episode, sim or real, as a queryable, replayable record.

Modules:

* :mod:`wam_gad.records` — the episode record stream (typed numpy batches)
* :mod:`wam_gad.db` — :class:`Database`: SQLite by default, PostgreSQL by URL
* :mod:`wam_gad.recorder` — :class:`Recorder`: incremental, crash-safe writes
* :mod:`wam_gad.gym_wrapper` — :class:`RecordEpisodes` for Gymnasium envs
* :mod:`wam_gad.lerobot` — export/import as a LeRobot v3 dataset
* :mod:`wam_gad.replay` — recorded commands and the trajectory distance (re-simulation: :mod:`wam_env.resim`)
* :mod:`wam_gad.rerun_log` — Rerun visualisation, live and from the database
* :mod:`wam_gad.analysis` — grasp quality (GraspIt!'s ε) and each episode's grasp summary
* :mod:`wam_gad.cli` — ``wam db ...``

The records and the errors are imported with the package; everything else
on first use, so the record types need neither SQLAlchemy nor Gymnasium (an
environment's ``info`` carries them: :mod:`wam_env` imports
:mod:`wam_gad.records` and nothing else of this package), and the recorder
and the database work without Gymnasium (the real-robot path).

Layer (issue 13): it imports the robot description and, for the control
modes defined once in the C++ core, :mod:`wamctl`; never a robot
(``wam_bridge``, ``wam_lab``) or a simulator (``wam_env``, MuJoCo).
"""

from __future__ import annotations

from typing import Any

from .errors import (CorruptDatabaseError, DatabaseBusyError, DatabaseError, DatabaseUnavailableError,
                     ExperimentNotFoundError, ExportError, GADError, NotAGraspDatabaseError, ReadOnlyDatabaseError,
                     RecordError, RecorderError, ReplayError, SchemaVersionError, StorageFullError, StudyNotFoundError)
from .records import (Calibration, ControllerTicks, EnvSteps, EpisodeSink, ExperimentInfo, GraspContacts,
                      HandSamples, Outcome, Source, TrackableTrack, TrackingFrames)

_LAZY = {"Database": "db", "Episode": "db", "ExperimentFilter": "db", "StudyRecord": "db", "default_path": "db",
         "resolve_url": "db",
         "Recorder": "recorder", "DatabaseSink": "recorder", "FlushReport": "recorder",
         "ExperimentRecord": "store",
         "RecordEpisodes": "gym_wrapper", "StreamEpisodes": "gym_wrapper", "RerunLogger": "rerun_log",
         "RecordVectorEpisodes": "vector_recording"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'wam_gad' has no attribute {name!r}")


__all__ = [
    "Database", "Episode", "ExperimentFilter", "ExperimentRecord", "StudyRecord", "default_path", "resolve_url",
    "Recorder", "DatabaseSink", "FlushReport", "RecordEpisodes", "StreamEpisodes", "RerunLogger",
    "Calibration", "ControllerTicks", "EnvSteps", "EpisodeSink", "ExperimentInfo", "GraspContacts",
    "HandSamples", "Outcome", "Source", "TrackableTrack", "TrackingFrames",
    "GADError", "RecordError", "RecorderError", "DatabaseError", "ExperimentNotFoundError",
    "CorruptDatabaseError", "NotAGraspDatabaseError", "ReadOnlyDatabaseError", "SchemaVersionError",
    "StorageFullError", "StudyNotFoundError",
    "DatabaseBusyError", "DatabaseUnavailableError", "ExportError", "ReplayError",
]
