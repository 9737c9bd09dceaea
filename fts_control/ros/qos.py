"""QoS profiles, one per kind of traffic (the README's topic table gives each topic's profile).

Reliable everywhere: lockstep must not lose a sample, and a reader of the per-sample topics
rides out a stall of up to a second from its queue.  The latched profiles (transient local)
give a late joiner (``ros2 topic echo``, ``ros2 bag record``, a restarted controller) the
last boundary and the metrics history.
"""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: per-sample data: reliable (lockstep must not lose a sample); 1 s deep at 10 kHz, so a slow reader
#: (supervisor, a recorder on a busy machine) rides out a stall without losing samples
QOS_SAMPLES = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
#: spindle phase: reliable, deeper in time than the samples (5 s at 200 Hz)
QOS_PHASE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
#: controller state: reliable, shallow
QOS_STATE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
#: iteration boundaries: reliable and latched (a late or restarted controller gets the last one)
QOS_LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: the controller's reader of the supervisor's latched topics: deeper than the writers' 1, so that a peer's
#: message cannot displace the supervisor's from the reader's queue before it is taken (one instance per topic)
QOS_LATCHED_READER = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=16, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: per-iteration metrics: reliable, latched history for late joiners (echo, bag)
QOS_METRICS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: lockstep acknowledgements (``progress``): reliable, volatile; a few hundred ms of acks at 100 Hz
QOS_PROGRESS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
QOS_CLOCK = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
QOS_DIAG = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
