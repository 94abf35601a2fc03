"""``roadfriction check-config FILE``: validate a configuration and print it resolved."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import yaml

from service.io.config_file import load_config


def add_subparser(sub: Any) -> None:
    """Register the command."""
    p = sub.add_parser(
        "check-config",
        help="validate a config file and print the resolved configuration",
        description="Validate FILE. Prints the resolved configuration (every default filled "
        "in); for an invalid file prints one line per problem naming the field and exits 78.",
    )
    p.add_argument("file", type=Path, metavar="FILE")
    p.add_argument("--json", action="store_true", help="print JSON instead of YAML")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Validate and print."""
    config = load_config(args.file)
    data = config.model_dump(mode="json")
    if args.json:
        print(json.dumps(data, indent=2))
    else:
        print(f"# {args.file}: valid", flush=True)
        print(yaml.safe_dump(data, sort_keys=False), end="")
    return 0
