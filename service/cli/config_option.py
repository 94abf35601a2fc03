"""``--config CFG`` as every offline command takes it, and what a missing default says.

Without ``--config`` a command reads ``config.yaml`` of the current directory (``run``:
``/etc/roadfriction/config.yaml``). When that file is not there the user may not know a
configuration was looked for at all, so the error names the option: ``config.yaml: no such
file (the default when --config is not given: name the car's configuration with --config
CFG)``, exit 78 as for any configuration error. Whether the path was given is also what the
"no mapped frame" warning (:mod:`service.cli.no_input`) bases its advice on.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from service.config import Config
from service.errors import ConfigError
from service.io.config_file import load_config

DEFAULT_CONFIG = Path("config.yaml")


def add_config_option(parser: Any, help_text: str, default: Path = DEFAULT_CONFIG) -> None:
    """``--config``/``-c``; ``help_text`` says what the configuration is used for."""
    parser.add_argument("--config", "-c", type=Path, default=None, metavar="CFG",
                        help=f"{help_text} (default: {default})")
    parser.set_defaults(config_default=default)


def config_path(args: argparse.Namespace) -> tuple[Path, bool]:
    """The configuration to read and whether it was named on the command line."""
    if args.config is not None:
        return Path(args.config), True
    return Path(args.config_default), False


def missing_default(path: Path) -> ConfigError:
    """The error for a default configuration file that is not there."""
    return ConfigError([f"{path}: no such file (the default when --config is not given: name "
                        "the car's configuration with --config CFG)"])


def load_cli_config(args: argparse.Namespace) -> tuple[Config, Path, bool]:
    """Load the configuration of ``args``: ``(config, path, given)``; a missing default file
    is :func:`missing_default`."""
    path, given = config_path(args)
    if not given and not path.exists():
        raise missing_default(path)
    return load_config(path), path, given
