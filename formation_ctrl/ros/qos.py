"""QoS profiles of every topic of a run (the table: docs/qos.md).

Matching: a reliable reader does not match a best-effort writer; a transient-local reader does
not match a volatile writer. So readers of data are volatile, and best effort by default: they
match every publisher, including ordinary ROS nodes (reliable or sensor-data QoS).
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# Latched one-off topics (run info, summary, time origin, recorder progress, readiness):
# reliable, transient local, so a reader that comes later still gets the last sample.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Reader of /formation/ready: latched, one sample per follower (each follower is its writer).
READY_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Send buffer of a data writer, in samples: a reliable reader may lag this far before it loses a
# sample (the recorder: a lockstep world stays within ``recorder_window`` (400) steps of it; in
# real time 10 s at 100 Hz). Volatile: it is never re-sent to a reader that joins late.
DATA_DEPTH = 1000
# Every data publisher (poses, odometry, /clock, commands, status, neighbours, markers) and the
# recorder's readers: reliable and volatile. Matches every volatile reader, reliable or best
# effort (ROS default and sensor-data QoS), and delivers every sample published after a
# reliable reader matched (the recorder's history holds what it has not taken yet).
DATA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DATA_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
# Readers of the control loop (followers, world) by default: best effort and volatile, so they
# match every publisher; a lost sample stays lost and the newest is delivered at once (the
# readers act on the newest sample). ``qos_reliability: reliable`` (formation-run) makes them
# reliable: lockstep needs every sample, in order.
CONTROL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                         reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.VOLATILE)
QOS_RELIABILITY = ("best_effort", "reliable")
DEFAULT_RELIABILITY = "best_effort"


def control_qos(reliability: str = DEFAULT_RELIABILITY) -> QoSProfile:
    """CONTROL_QOS with the reliability named by the ``qos_reliability`` parameter.

    ``best_effort`` (default): matches every publisher (reliable or best effort); a lost sample
    stays lost and the newest is delivered at once. ``reliable``: lost samples are re-sent and
    delivered in order (over a lossy link newer samples wait behind a lost one); matches only
    reliable publishers (every publisher of this project, ROS's default QoS; not sensor-data
    QoS). Both are volatile: a reader that starts late receives only new samples.
    """
    if reliability not in QOS_RELIABILITY:
        raise ValueError(f"parameter 'qos_reliability': {reliability!r} is not one of "
                         f"{', '.join(QOS_RELIABILITY)}")
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=CONTROL_QOS.depth,
                      reliability=(ReliabilityPolicy.RELIABLE if reliability == "reliable"
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=DurabilityPolicy.VOLATILE)
