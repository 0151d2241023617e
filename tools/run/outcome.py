"""What became of the ECU in a run: the record the run's nodes report (``tools.run.processes``,
``tools.run.in_process``), and what the summary, the recording and the command's messages say of it."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EcuEnd:
    """The ECU lived to the end (all None), died (``exit``, and when), or stopped answering while it lived
    (``hung_at_s``). Either way the run went on, the simulator on the driver's pressure."""

    exit: str | None = None  #: how it died: "exit status 1", "killed by signal 9", "raised ..."
    died_at_s: float | None = None  #: the simulated time of the last tick it answered [s], where its trace says
    hung_at_s: float | None = None  #: when it went silent for good, alive [s]

    def summary_fields(self) -> dict:
        """Its keys of summary.json (``ecu_exit``, ``ecu_died_at_s``, ``ecu_hung_at_s``), those known."""
        fields = {"ecu_exit": self.exit, "ecu_died_at_s": self.died_at_s, "ecu_hung_at_s": self.hung_at_s}
        return {k: v for k, v in fields.items() if v is not None}

    def events(self) -> list[tuple[float, str, str]]:
        """Its events of the recording: (simulated time [s], level, text)."""
        if self.exit is not None:
            return [(self.died_at_s or 0.0, "ERROR", f"the ECU died ({self.exit})")]
        if self.hung_at_s is not None:
            return [(self.hung_at_s, "ERROR", "the ECU stopped answering (hung)")]
        return []

    def message(self) -> str | None:
        """What the command says of it at the end, or None where it lived and answered."""
        if self.exit is not None:
            return (
                f"absim run: the ECU died ({self.exit}) at {self.died_at_s or 0:.2f} s; "
                "the simulator fell back to the driver's pressure"
            )
        if self.hung_at_s is not None:
            return (
                f"absim run: the ECU stopped answering at {self.hung_at_s:.3f} s without dying (hung); "
                "the simulator fell back to the driver's pressure"
            )
        return None
