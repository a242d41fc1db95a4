"""The QoS profiles the nodes share, in one place.

* `HISTORY_QOS`: what the live nodes publish the recorded topics with (`recording.RUN_TOPICS`:
  joint states, commands, reference, EE state), keeping as much history as a recorder
  queues. A reliable writer drops what falls out of its history unacknowledged, and a
  recorder on a loaded machine can fall seconds behind (with depth 1000 it lost a fifth of a
  run under a CPU hog). The recorder subscribes with the same profile.
* `REALTIME_HISTORY_QOS`: the same topics from a process that owns a 1 kHz loop of wall time
  (a robot, a real-time sim): 1 s of history. Fast DDS makes a reliable writer pay for a
  matched reader that stops acknowledging (killed, suspended, starved): on every publish while
  it lasts, and once more when the reader's lease ends (20 s on), in a time that grows with
  the square of the samples it never acknowledged. rclpy's publish holds the GIL throughout,
  so the loop stops with it. `bench/dds_reader_bench.py`, four topics at 1 kHz and a reader
  killed: a cycle blocked 570 ms with depth 10,000 (the arm's watchdog is 50 ms), 34 ms
  with 2,000, 14 ms with 1,000. A recorder of a real robot must keep within 1 s.
* `LATEST_QOS`: reliable, depth 1, for the 1 kHz inputs where only the newest message counts
  (the controller's joint states, the bridge's commands, the sim's /clock).
"""

from __future__ import annotations

from rclpy.qos import QoSProfile, ReliabilityPolicy

RECORDER_DEPTH = 10_000  # messages queued per subscription: 10 s of 1 kHz states
HISTORY_QOS = QoSProfile(depth=RECORDER_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
REALTIME_DEPTH = 1000  # 1 s of 1 kHz states
REALTIME_HISTORY_QOS = QoSProfile(depth=REALTIME_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
LATEST_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
