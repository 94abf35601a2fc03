"""Building a ready estimator and frame pipeline from a configuration: the one start-up path
that every front end (``estimate``, ``replay``, the daemon) shares, so that the same configuration
always gives the same filter taps and the same calibration.
"""

from __future__ import annotations

import logging
import ssl
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from service.can.mapping import InputMapping, OutputSpec, build_mappings
from service.config import Config
from service.core.estimator import FrictionEstimator
from service.core.ofd import OFDDesign
from service.errors import ConfigError, InputDataError
from service.extras import missing_extra
from service.io.config_file import resolve_path
from service.io.paths import file_identity
from service.io.state_file import LoadResult, LoadStatus, load_state
from service.io.tap_cache import TapCache
from service.processor import FrameProcessor

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Startup:
    """What start-up produced, and where each piece came from."""

    estimator: FrictionEstimator
    design: OFDDesign
    taps_source: str
    state_path: Path
    state_restored: bool
    warnings: tuple[str, ...]
    state_load: LoadResult | None = None
    """What reading the state file found (``None``: not read)."""


def build_estimator(
    config: Config,
    config_path: Path | None = None,
    *,
    state_path: Path | None = None,
    use_state: bool = True,
    tap_cache_dir: Path | None = None,
    own_state: bool = False,
    not_state: Sequence[tuple[str, Path]] = (),
) -> Startup:
    """Taps from the cache (designing only on a miss), then the persisted calibration.

    A missing state file is a normal first start. What happens to one that cannot be used
    depends on whose it is:

    * ``own_state`` (the daemon, its ``files.state_file`` or ``run --state``): a corrupt file
      is set aside by :func:`service.io.state_file.load_state` and start-up continues from
      factory values with one warning; an unreadable one, or one that is not a regular file,
      stays where it is (``Startup.state_load`` says so: the daemon must not save over it).
      ``not_state`` lists ``(label, path)`` of the inputs the state file must not be (the
      configuration, the DBC files): one of them as the state file is a ConfigError, before
      anything is read.
    * otherwise (offline commands): the file is only read. Unreadable, not a regular file or
      not a valid state document: :class:`~service.errors.InputDataError` (exit 65) naming it;
      the file is left untouched.
    """
    cache_dir = tap_cache_dir or resolve_path(config_path, config.files.tap_cache_dir)
    design, source = TapCache(cache_dir).get_or_design(config.estimator.differentiator)
    estimator = FrictionEstimator(config.estimator, design.taps)
    warnings: list[str] = []
    restored = False
    path = state_path or resolve_path(config_path, config.files.state_file)
    loaded: LoadResult | None = None
    if use_state:
        if own_state:
            _refuse_input_as_state(path, [("configuration", config_path), *not_state])
        loaded = load_state(path, set_aside=own_state)
        if not own_state and loaded.status not in (LoadStatus.LOADED, LoadStatus.MISSING):
            raise InputDataError(f"{path}: {loaded.problem}; the file is left untouched")
        if loaded.warning:
            warnings.append(loaded.warning)
        if loaded.payload is not None:
            warnings.extend(estimator.restore_calibration(loaded.payload))
            restored = True
    for w in warnings:
        log.warning("%s", w)
    return Startup(estimator, design, source, path, restored, tuple(warnings), loaded)


def _refuse_input_as_state(path: Path, inputs: Sequence[tuple[str, Path | None]]) -> None:
    """The daemon sets a corrupt state file aside and replaces it: it must not be one of its
    own inputs (``files.state_file: config.yaml`` would rename the configuration away)."""
    identity = file_identity(path)
    if identity is None:
        return
    for label, other in inputs:
        if other is not None and file_identity(other) == identity:
            raise ConfigError([f"files.state_file: {path} is the same file as the {label} "
                               f"{other}; refusing to use it as the calibration state"])


@dataclass(frozen=True)
class Pipeline:
    """A ready frame processor and what start-up produced on the way."""

    processor: FrameProcessor
    startup: Startup
    mapping: InputMapping
    output: OutputSpec


def build_pipeline(
    config: Config,
    config_path: Path | None = None,
    *,
    state_path: Path | None = None,
    use_state: bool = True,
    tap_cache_dir: Path | None = None,
    channel: str | None = None,
    own_state: bool = False,
) -> Pipeline:
    """The estimator (as :func:`build_estimator`), the input mapping and the output encoder:
    everything between received frames and published frames, for the daemon and ``replay``.
    ``own_state``: as for :func:`build_estimator` (the DBC files are inputs the state file must
    not be).

    Raises:
        ConfigError: the role mapping does not match the DBC files (one line per problem).
    """
    mapping, output = build_mappings(config, config_path)
    start = build_estimator(
        config, config_path, state_path=state_path, use_state=use_state,
        tap_cache_dir=tap_cache_dir, own_state=own_state,
        not_state=[("DBC", mapping.database.path), ("output DBC", output.database.path)],
    )
    for w in (mapping.database.warning, output.database.warning):
        if w:
            log.warning("%s", w)  # (a DBC loaded with strict=False: said once, at start)
    processor = FrameProcessor(
        start.estimator, mapping, output, fault_hold_s=config.can.fault_hold_s, channel=channel
    )
    return Pipeline(processor, start, mapping, output)


@dataclass(frozen=True)
class PipelineCheck:
    """What :func:`check_pipeline` found: the resolved mapping and output, where the filter
    taps will come from, and the state file the daemon would use."""

    mapping: InputMapping
    output: OutputSpec
    taps_source: str
    """``"cache"``, ``"package"``, or ``"none"``: not found, designed at the first start."""
    state_path: Path
    warnings: tuple[str, ...]
    mqtt: MqttFiles | None = None
    """The ``mqtt:`` section's files, resolved and checked (``None``: no live events)."""


@dataclass(frozen=True)
class MqttFiles:
    """The files of the ``mqtt:`` section, relative paths resolved against the config file's
    directory: the event queue's directory and the TLS files (CA, client certificate, key)."""

    queue_dir: Path
    tls: tuple[Path, Path | None, Path | None] | None


def check_mqtt(config: Config, config_path: Path | None = None) -> MqttFiles | None:
    """What the daemon's ``mqtt:`` section needs before it starts: the ``fleet`` extra, and TLS
    files that exist and load (a CA that is not a PEM certificate, a certificate and key that do
    not belong together). Reaching the broker is not checked: at run time an unreachable
    broker, or one whose certificate the CA does not vouch for, is retried while events wait
    on disk, and the journal says why.

    Raises:
        ConfigError: one line per problem, naming the ``mqtt.tls`` field and the file.
    """
    m = config.mqtt
    if m is None:
        return None
    where = str(config_path) if config_path is not None else "config"
    missing = missing_extra("mqtt", "paho")
    if missing is not None:
        raise ConfigError([f"{where}: {missing}"])
    tls = None
    if m.tls is not None:
        ca = resolve_path(config_path, m.tls.ca_file)
        cert = None if m.tls.cert_file is None else resolve_path(config_path, m.tls.cert_file)
        key = None if m.tls.key_file is None else resolve_path(config_path, m.tls.key_file)
        problems = [f"{where}: mqtt.tls.{name}: {f}: no such file"
                    for name, f in (("ca_file", ca), ("cert_file", cert), ("key_file", key))
                    if f is not None and not f.is_file()]
        if problems:
            raise ConfigError(problems)
        context = ssl.create_default_context(ssl.Purpose.SERVER_AUTH)
        try:
            context.load_verify_locations(cafile=str(ca))
        except (ssl.SSLError, OSError, ValueError) as exc:
            raise ConfigError([f"{where}: mqtt.tls.ca_file: {ca}: not a PEM certificate "
                               f"({exc})"]) from None
        if cert is not None:
            try:
                context.load_cert_chain(str(cert), None if key is None else str(key))
            except (ssl.SSLError, OSError, ValueError) as exc:
                raise ConfigError([f"{where}: mqtt.tls.cert_file/key_file: {cert}, {key}: not a "
                                   f"PEM certificate and its private key ({exc})"]) from None
        tls = (ca, cert, key)
    return MqttFiles(resolve_path(config_path, m.queue_dir), tls)


def check_pipeline(
    config: Config,
    config_path: Path | None = None,
    *,
    state_path: Path | None = None,
    tap_cache_dir: Path | None = None,
) -> PipelineCheck:
    """Every step of the daemon's :func:`build_pipeline` that can refuse a configuration, and
    nothing that writes: the mappings, the state file not being an input, the estimator and
    the frame processor (decoder, encoder) built as the daemon builds them. The taps are only
    looked up (a design missing from the cache is made at the first start, not here) and the
    state file is not read. ``check-config`` runs this, so that what it calls valid starts.

    Raises:
        ConfigError: one line per problem, as the daemon's start would report it.
    """
    mapping, output = build_mappings(config, config_path)
    path = state_path or resolve_path(config_path, config.files.state_file)
    _refuse_input_as_state(path, [("configuration", config_path),
                                  ("DBC", mapping.database.path),
                                  ("output DBC", output.database.path)])
    cache_dir = tap_cache_dir or resolve_path(config_path, config.files.tap_cache_dir)
    design, source = TapCache(cache_dir).lookup(config.estimator.differentiator)
    if design is not None:
        FrameProcessor(FrictionEstimator(config.estimator, design.taps), mapping, output,
                       fault_hold_s=config.can.fault_hold_s)
    warnings = tuple(w for w in (mapping.database.warning, output.database.warning) if w)
    return PipelineCheck(mapping, output, source, path, warnings, check_mqtt(config, config_path))
