"""One exception tree for the Grasp Acquisition Database.

Callers catch :class:`GADError` for anything this package refuses, or a
subclass for one failure domain. Every message names what was wrong (the
database URL, the experiment id, the record field) so that a researcher
reading a traceback at the robot knows what to fix.
"""

from __future__ import annotations


class GADError(Exception):
    """Base class of every error raised by :mod:`wam_gad`."""


class RecordError(GADError, ValueError):
    """A record handed to the recorder or logger is malformed (wrong shape,
    wrong dtype, unknown key); the message names the record and field."""


class DatabaseError(GADError):
    """The database cannot be used as asked. Subclasses say why."""

    def __init__(self, message: str, *, url: str | None = None):
        super().__init__(f"{message} [database: {url}]" if url else message)
        self.url = url


class ExperimentNotFoundError(DatabaseError, KeyError):
    """No experiment with the given id (or uuid) exists in the database."""

    def __init__(self, experiment: int | str, *, url: str | None = None):
        DatabaseError.__init__(self, f"no experiment with id {experiment!r}", url=url)
        self.experiment = experiment

    def __str__(self) -> str:  # KeyError would repr() the message otherwise
        return self.args[0]


class CorruptDatabaseError(DatabaseError):
    """The file is not an SQLite database, or its pages are damaged. Opening
    for writing and beginning an experiment check first and refuse before
    anything is written; a write that meets a damaged page later raises it too."""


class ReadOnlyDatabaseError(DatabaseError):
    """The database was asked to write, but it is on read-only storage (or
    was opened with ``read_only=True``); it can still be opened for reading."""


class NotAGraspDatabaseError(DatabaseError):
    """The database holds tables, but not those of a grasp database."""


class SchemaVersionError(DatabaseError):
    """The database's schema was written by a newer wam_gad than this one."""

    def __init__(self, found: int, supported: int, *, url: str | None = None):
        super().__init__(
            f"database schema version {found} is newer than this wam_gad supports "
            f"(up to {supported}); upgrade wam-testbed to read it", url=url)
        self.found = found
        self.supported = supported


class StorageFullError(DatabaseError):
    """The disk (or the database's size limit) is full. The transaction that
    hit the limit was rolled back; everything committed before it is intact."""


class DatabaseBusyError(DatabaseError):
    """Another process holds the write lock for longer than the busy timeout."""


class DatabaseUnavailableError(DatabaseError):
    """The database server cannot be reached, or the URL is not usable."""


class RecorderError(GADError):
    """A recorder was used out of order (write after close, close twice)."""


class ExportError(GADError):
    """An export or import cannot be done; the message names the file or
    experiments concerned."""


class ReplayError(GADError):
    """An experiment cannot be replayed (no environment id, no actions)."""


class ViewerError(GADError):
    """The Rerun viewer could not be started or reached."""


class StudyNotFoundError(DatabaseError, KeyError):
    """No grasp study with the given id, uuid or name exists in the database."""

    def __init__(self, study: int | str, *, url: str | None = None):
        DatabaseError.__init__(self, f"no study {study!r} (wam experiment list shows them)", url=url)
        self.study = study

    def __str__(self) -> str:
        return self.args[0]


class FilterError(GADError, ValueError):
    """A filter, sort order or page that cannot be applied (the website's and the CLI's queries)."""


class CurationError(GADError, ValueError):
    """A note, a label or a trash operation that cannot be stored as given."""
