"""``qmhil log``: review a run's MCAP recording (info, summary, plot, export), always by streaming."""

from qmhil.recording.reader import NotMcapError

__all__ = ["LogError", "NotMcapError"]


class LogError(Exception):
    """A recording that cannot answer the request (no such topic, nothing to plot); one line for the CLI."""
