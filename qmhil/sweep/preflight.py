"""The pre-flight verdict of one sweep case: ``qmhil check``'s, when that module is installed.

One small adapter so the sweep follows the check's interface in one place: ``qmhil.check.check_scenario(sc)``
returns a report with ``accepted: bool``, ``binding: str`` (the binding limit: "thrust", "friction",
"stability", "torque", ...) and ``sentence: str``. Without ``qmhil.check`` every case is ``n/a`` and flies.
"""

from __future__ import annotations

from dataclasses import dataclass

from qmhil.config import Scenario

__all__ = ["Verdict", "preflight"]


@dataclass(frozen=True)
class Verdict:
    check: str  # "accepted" | "refused: <binding>" | "n/a" | "error"
    binding: str = ""  # the binding limit's name ("" if none)
    sentence: str = ""  # the check's sentence, or the error message

    @property
    def refused(self) -> bool:
        return self.check.startswith("refused")


def preflight(sc: Scenario) -> Verdict:
    """The check's verdict on ``sc``; ``n/a`` if ``qmhil.check`` is not there, ``error`` if it raised."""
    try:
        from qmhil.check import check_scenario  # type: ignore[import-not-found, unused-ignore]
    except ImportError:
        return Verdict("n/a")
    try:
        rep = check_scenario(sc)
    except Exception as e:  # a check that raises is a bug to report, not a reason to lose the case
        return Verdict("error", "", f"{type(e).__name__}: {e}")
    binding = str(getattr(rep, "binding", "") or "")
    sentence = str(getattr(rep, "sentence", "") or "")
    if bool(rep.accepted):
        return Verdict("accepted", binding, sentence)
    return Verdict(f"refused: {binding or 'unknown'}", binding, sentence)
