"""One MCAP recording per run: JSON channels with their JSON Schema."""

from qmhil.recording.writer import McapRecorder, json_schema_of

__all__ = ["McapRecorder", "json_schema_of"]
