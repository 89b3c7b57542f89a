"""One MCAP recording per run: JSON channels with explicit JSON Schemas, Foxglove scene topics, metadata."""

from qmhil.recording.metadata import recording_metadata
from qmhil.recording.reader import NotMcapError, RecordedMessage, Recording
from qmhil.recording.writer import McapRecorder, TopicSpec, json_schema_of

__all__ = ["McapRecorder", "NotMcapError", "RecordedMessage", "Recording", "TopicSpec", "json_schema_of",
           "recording_metadata"]
