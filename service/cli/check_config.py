"""``roadfriction check-config FILE``: validate a configuration — its values and its role
mapping against the DBC files — and print it resolved, with the kernel CAN filters the daemon
will install. It runs every check of the daemon's start-up (:func:`service.startup.check_pipeline`):
what it calls valid, ``run`` and ``replay`` accept."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import yaml

from service.can.mapping import ground_speed_source
from service.core import core_build
from service.io.config_file import load_config
from service.startup import check_pipeline


def add_subparser(sub: Any) -> None:
    """Register the command."""
    p = sub.add_parser(
        "check-config",
        help="validate a config file and print the resolved configuration",
        description="Validate FILE. Prints the resolved configuration (every default filled "
        "in); for an invalid file prints one line per problem naming the field and exits 78.",
    )
    p.add_argument("file", type=Path, metavar="FILE", help="the configuration file to check")
    p.add_argument("--json", action="store_true", help="print JSON instead of YAML")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Validate and print."""
    config = load_config(args.file)
    check = check_pipeline(config, args.file)
    mapping, output = check.mapping, check.output
    data = config.model_dump(mode="json")
    filters = mapping.can_filters()
    warnings = list(check.warnings)
    taps = {"cache": "from the tap cache", "package": "shipped with the package",
            "none": "not cached: designed at the first start (seconds)"}[check.taps_source]
    if args.json:
        print(json.dumps({"config": data, "can_filters": filters, "warnings": warnings,
                          "ground_speed": ground_speed_source(config, mapping),
                          "taps": check.taps_source, "state_file": str(check.state_path),
                          "core": core_build()},
                         indent=2))
    else:
        print(f"# {args.file}: valid", flush=True)
        for w in warnings:
            print(f"# warning: {w}")
        ids = ", ".join(
            f"0x{f['can_id']:X} ({m.name})" for f, m in
            zip(filters, [mapping.messages[k] for k in sorted(mapping.messages)], strict=True)
        )
        print(f"# inputs: {ids}; output: 0x{output.frame_id:X} ({output.name}) every "
              f"{output.cycle_s * 1000:g} ms, E2E data ID 0x{output.data_id:04X}")
        print(f"# {ground_speed_source(config, mapping)}")
        print(f"# filter taps {taps}; calibration state {check.state_path}")
        print(f"# core: {core_build()}")
        if check.mqtt is not None and config.mqtt is not None:
            m = config.mqtt
            port = m.port or (8883 if check.mqtt.tls else 1883)
            print(f"# live events: mqtt{'s' if check.mqtt.tls else ''}://{m.broker}:{port} "
                  f"topic {m.topic.replace('{vehicle}', m.vehicle)}, queued in "
                  f"{check.mqtt.queue_dir} (at most {m.queue_max_events:,} events)")
        print(yaml.safe_dump(data, sort_keys=False), end="")
    return 0
