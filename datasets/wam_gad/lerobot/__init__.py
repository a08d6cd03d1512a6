"""Export to, and import from, LeRobot v3.0 datasets (parquet, via pyarrow).

* :mod:`.export` writes the controller level (one frame per tick) with the
  database's other streams beside it, :mod:`.reader` reads it back without
  loss; :mod:`.layout` holds the format's files and constants.
"""

from .export import ExportReport, export_lerobot
from .reader import import_lerobot, read_lerobot

__all__ = ["ExportReport", "export_lerobot", "import_lerobot", "read_lerobot"]
