"""What the campaign paths raise, apart from each other: the in-process one needs no rclpy,
the ROS ones import this and not the campaign (no import cycle)."""


class RunFailed(RuntimeError):
    """One run did not complete (aborted, or its recording lost messages)."""
