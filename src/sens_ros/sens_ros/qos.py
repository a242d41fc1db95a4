"""The QoS profiles the nodes share, in one place.

* `HISTORY_QOS`: what the live nodes publish the recorded topics with (`recording.RUN_TOPICS`:
  joint states, commands, reference, EE state), keeping as much history as a recorder
  queues. A reliable writer drops what falls out of its history unacknowledged, and a
  recorder on a loaded machine can fall seconds behind (with depth 1000 it lost a fifth of a
  run under a CPU hog). The recorder subscribes with the same profile.
* `LATEST_QOS`: reliable, depth 1, for the 1 kHz inputs where only the newest message counts
  (the controller's joint states, the bridge's commands, the sim's /clock).
"""

from __future__ import annotations

from rclpy.qos import QoSProfile, ReliabilityPolicy

RECORDER_DEPTH = 10_000  # messages queued per subscription: 10 s of 1 kHz states
HISTORY_QOS = QoSProfile(depth=RECORDER_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
LATEST_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
