"""The fake controller's per-cycle CSV log: one row per cycle with the arm's true joints
and TCP position, the references in force, the seqno sent and whether a correction was
applied (see LOG_COLUMNS)."""

import csv

from drake_pathfollow.control.joint_vectors import NUM_JOINTS
from drake_pathfollow.egm.fake_controller.config import TIME_TOLERANCE

# The per-cycle log's columns: time (s), the measured joints q (rad), the references in
# force this cycle before the joint-limit clamp (q_ref rad, v_ref rad/s), the seqno of
# the cycle's EgmRobot, whether a new correction was applied this cycle (1/0), and the
# TCP position p_WE (m) of the arm (the true one, whatever feedback faults report).
LOG_COLUMNS = (["time"] + [f"q_{i + 1}" for i in range(NUM_JOINTS)]
               + [f"q_ref_{i + 1}" for i in range(NUM_JOINTS)] + ["seqno", "applied"]
               + [f"v_ref_{i + 1}" for i in range(NUM_JOINTS)]
               + ["p_WE_x", "p_WE_y", "p_WE_z"])
# The per-cycle log is flushed at least this often (s of the controller's clock), so a
# killed process leaves what it logged.
CSV_FLUSH_INTERVAL = 0.5


class CycleLog:
    """The CSV file at ``path``, written from its header row on, one :meth:`Write` per
    cycle."""

    def __init__(self, path: str):
        # Open for the whole session, a row a cycle: no context manager fits.
        self._file = open(path, "w", newline="")  # noqa: SIM115
        self._writer = csv.writer(self._file)
        self._writer.writerow(LOG_COLUMNS)
        self._flushed_at = None

    def Write(self, now: float, elapsed: float, position, q_ref, seqno: int,
              applied: bool, v_ref, p_WE) -> None:
        """Writes the row of the cycle at ``now`` (s), ``elapsed`` since the start."""
        self._writer.writerow([f"{elapsed:.6f}", *position, *q_ref, seqno, int(applied),
                               *v_ref, *p_WE])
        if (self._flushed_at is None
                or now - self._flushed_at >= CSV_FLUSH_INTERVAL - TIME_TOLERANCE):
            self._file.flush()
            self._flushed_at = now

    def Flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()
