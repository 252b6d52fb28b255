"""Run records: the in-memory :class:`RunRecord`, its folder of chunks on disk, atomic files.

``record`` (the dataclass), ``format`` (the layout on disk), ``writer`` and ``reader``
(streamed chunk by chunk or whole), ``legacy`` (format version 1), ``buffer`` (rows into
chunks), ``atomic`` (files written whole or not at all).
"""

from .atomic import atomic_write
from .reader import StoredRecord, load_record, open_record
from .record import RunRecord
from .writer import RecordWriter, save_record

__all__ = ["RecordWriter", "RunRecord", "StoredRecord", "atomic_write", "load_record",
           "open_record", "save_record"]
