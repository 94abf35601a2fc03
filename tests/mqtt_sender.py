"""A stand-in for the daemon's event output in its own process (tests/test_mqtt.py): the
daemon's :class:`service.daemon.mqtt_publisher.EventPublisher` with its queue directory,
submitting ``N`` events numbered from ``FIRST`` one per 50 ms, then staying up (publishing what
is queued) until it is killed or ``--exit-when-empty`` finds its queue empty.

    python tests/mqtt_sender.py QUEUE_DIR PORT FIRST N [--exit-when-empty]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from service.config import MqttConfig
from service.daemon.mqtt_publisher import EventPublisher


def main() -> int:
    queue_dir, port, first, n = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), int(
        sys.argv[4])
    cfg = MqttConfig(broker="127.0.0.1", port=port, vehicle="car-7", keepalive_s=5,
                     queue_max_events=1000)
    pub = EventPublisher(cfg, queue_dir)
    pub.start()
    for i in range(first, first + n):
        pub.submit({"kind": "vehicle", "event_id": f"{i:016x}", "vehicle": "car-7",
                    "log": "can0", "t_start": float(i), "t_end": float(i) + 1.0,
                    "friction_class": "high", "position": None, "seq": i})
        time.sleep(0.05)
    print("submitted", flush=True)
    while True:
        time.sleep(0.1)
        if "--exit-when-empty" in sys.argv and len(pub.queue) == 0 and pub._inbox.empty():
            pub.stop()
            print("empty", flush=True)
            return 0


if __name__ == "__main__":
    raise SystemExit(main())
