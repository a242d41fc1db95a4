"""What a reader that dies costs a 1 kHz publisher, by the writers' history depth.

    .venv/bin/python bench/dds_reader_bench.py [--depths 10000 2000 1000] [--seconds 40]
        [--reader killed stopped short] [--out FILE]

A publisher process sends four topics at 1 kHz (as a robot's controller does: joint states,
commands, reference, EE state), reliable, with the given history depth. After 8 s a reader of
all four (the recorder's QoS) starts; 5 s later it is SIGKILLed (`killed`) or SIGSTOPped
(`stopped`: suspended, as with Ctrl-Z). Fast DDS keeps what the reader never acknowledged until
its lease ends (20 s), then drops it. `short`: instead, from 5 s on, 20 processes one after
another each subscribe to one topic, take 5 messages and exit (as the bring-up bench reads
the joints; Fast DDS 2.14 can then wait 333 ms opening a shared-memory port,
eProsima/Fast-DDS#6535). The publisher measures each cycle's four publishes.
Wall time, this machine: the figures are medians of nothing; compare rows of one run. Writes
bench/results/dds_reader.json (or --out) and prints a table; nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results" / "dds_reader.json"
READER_AT_S, READER_FOR_S = 8.0, 5.0

PUBLISHER = """
import json, sys, time, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
depth, seconds = int(sys.argv[1]), float(sys.argv[2])
rclpy.init()
node = rclpy.create_node("bench_publisher")
qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
pubs = [node.create_publisher(JointState, f"bench_topic{i}", qos) for i in range(4)]
msg = JointState(name=[f"j{i}" for i in range(7)], position=[0.0] * 7)
t0 = time.monotonic(); due = t0; cycles = []
while time.monotonic() - t0 < seconds:
    start = time.monotonic()
    for pub in pubs:
        pub.publish(msg)
    cycles.append((start - t0, time.monotonic() - start))
    due += 1e-3
    time.sleep(max(0.0, due - time.monotonic()))
print(json.dumps(cycles))
"""
READER = """
import time, rclpy
from sensor_msgs.msg import JointState
from sens_ros.qos import HISTORY_QOS
rclpy.init()
node = rclpy.create_node("bench_reader")
for i in range(4):
    node.create_subscription(JointState, f"bench_topic{i}", lambda m: None, HISTORY_QOS)
while True:
    rclpy.spin_once(node, timeout_sec=0.1)
"""


SHORT_READER = """
import rclpy
from sensor_msgs.msg import JointState
rclpy.init()
node = rclpy.create_node("bench_short_reader")
got = []
node.create_subscription(JointState, "bench_topic0", got.append, 10)
while len(got) < 5:
    rclpy.spin_once(node, timeout_sec=1.0)
"""
SHORT_READERS, SHORT_FROM_S, SHORT_EVERY_S = 20, 5.0, 2.0


def one(depth: int, reader: str, seconds: float, env: dict) -> dict:
    pub = subprocess.Popen(
        [sys.executable, "-c", PUBLISHER, str(depth), str(seconds)],
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )
    sub = None
    if reader == "short":  # the publisher must outlive them: --seconds 100
        time.sleep(SHORT_FROM_S)
        for _ in range(SHORT_READERS):
            subprocess.run([sys.executable, "-c", SHORT_READER], env=env, timeout=60)
            time.sleep(SHORT_EVERY_S)
        ended = SHORT_FROM_S
    else:
        time.sleep(READER_AT_S)
        sub = subprocess.Popen([sys.executable, "-c", READER], env=env)
        time.sleep(READER_FOR_S)
        sub.send_signal(signal.SIGKILL if reader == "killed" else signal.SIGSTOP)
        ended = READER_AT_S + READER_FOR_S
    out, _ = pub.communicate(timeout=seconds + 120)
    if sub is not None:
        sub.kill()
        sub.wait()
    cycles = json.loads(out)
    after = sorted((d * 1e3 for t, d in cycles if t >= ended), reverse=True)
    before = [d * 1e3 for t, d in cycles if t < min(READER_AT_S, SHORT_FROM_S)]
    return {
        "depth": depth,
        "reader": reader,
        "worst_ms_before_reader": max(before),
        "worst_ms_after": after[0],
        "next_worst_ms_after": after[1:4],
        "cycles_after": len(after),
        "over_2ms": sum(d > 2 for d in after),
        "over_10ms": sum(d > 10 for d in after),
        "over_50ms": sum(d > 50 for d in after),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--depths", type=int, nargs="+", default=[10_000, 2000, 1000])
    parser.add_argument(
        "--reader", nargs="+", default=["killed"], choices=["killed", "stopped", "short"]
    )
    parser.add_argument("--seconds", type=float, default=40.0, help="per row (the lease: 20 s)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    env = dict(os.environ)
    env.update(
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        ROS_DOMAIN_ID=str(random.randint(150, 200)),
        AMENT_PREFIX_PATH=sys.prefix,
    )
    rows = []
    for reader in args.reader:
        for depth in args.depths:
            rows.append(one(depth, reader, args.seconds, env))
            r = rows[-1]
            print(
                f"{reader:8s} depth {depth:6d}: worst cycle {r['worst_ms_after']:7.1f} ms "
                f"(before the reader {r['worst_ms_before_reader']:.1f}); cycles > 2 ms "
                f"{r['over_2ms']}, > 10 ms {r['over_10ms']}, > 50 ms {r['over_50ms']} "
                f"of {r['cycles_after']}",
                flush=True,
            )
    args.out.write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
