"""``roadfriction replay LOG... --config CFG``: what the daemon would have said over recorded logs.

Reads every python-can log format (``.log`` candump -L, ``.asc``, ``.blf``, ``.trc``, ``.csv``,
``.mf4`` with the ``mf4`` extra, and ``.gz`` of them) through the daemon's own decoder,
estimator and encoder. Outputs on request: ``--events`` (JSONL, one object per maneuver per
braked wheel), ``--series`` (the estimator's per-sample output; formerly ``--csv``),
``--output-log`` (the published ``RoadFriction`` frames, any python-can format; ``.log`` reads
with ``cantools decode`` and ``canplayer``),
``--report DIR`` (figures and ``index.md``). A summary goes to stdout at the end.

Calibration: factory k* unless ``--state FILE`` names a calibration to start from, so that a
replay is reproducible; ``--save-state FILE`` writes the calibration reached at the end.
``--state`` is only read: a file that is missing, unreadable or not a calibration state is an
error (65) and stays as it is. ``--save-state`` replaces only a calibration state document (or
creates the file).

Files: no output may be an input (a log, the configuration, a DBC file, ``--state``; also not
through a symbolic or hard link), two outputs may not be the same file, and no output replaces
a block device or socket (``--save-state``: anything but a regular file); each is refused with
one line, exit 73, before anything is written. ``--save-state`` may name the ``--state`` file.

Channels: the daemon reads one interface, a log may hold several buses. ``--channel NAME``
replays only the frames of that channel (python-can's ``Message.channel`` as text: ``can0`` in a
candump log, ``0``/``1``… in ``.asc``/``.blf``, counted from 0); frames without a channel (``.csv``)
are kept, with a warning. Without ``--channel`` every frame is replayed, and when mapped IDs
arrived on more than one channel one warning line names the channels and counts and suggests
``--channel``; the exit status stays 0. ``can.bus.channel`` of the config is not used: it names
the daemon's interface, not a channel of the recording.

Exit status: 0; 65 when a file is not a log of its format or of any format read here
(``README.md``; everything before it has been processed and every output written) or
``--state`` is not a usable calibration; 66 when no mapped frame was accepted, so nothing was
estimated (a log of another car, the wrong or the default configuration, an empty log; after
the outputs are written, with a warning naming the likely cause); 73 when an output cannot be
created or written or is refused (above); 78 for a bad configuration (a missing default
``config.yaml`` says to name one with ``--config``); 2 for usage errors, and when
``--channel`` matched no frame of the logs (after the outputs are written); 130 when
interrupted (Ctrl-C). Garbled lines inside a log are reported (``FILE:line N: reason``) and
skipped; they do not change the exit status.
"""

from __future__ import annotations

import argparse
import json
import sys
from contextlib import ExitStack
from pathlib import Path
from typing import Any, cast

from can.io.generic import MessageWriter

from service.cli.config_option import add_config_option, config_path, load_cli_config
from service.cli.no_input import nothing_estimated
from service.cli.progress import Progress
from service.errors import EX_NOINPUT, EX_USAGE, InputDataError, UsageError
from service.fleet.manifest import vehicle_from_config, vehicle_name_ok
from service.io.can_log import NO_CHANNEL, channel_name, open_log_writer
from service.io.events_jsonl import EventsWriter
from service.io.input_file import InputFileError, read_input
from service.io.output_stream import GuardedOutput, open_text_output
from service.io.paths import OutputKind, PathGuard
from service.io.state_file import check_replaceable, write_state
from service.io.timeseries_csv import TimeseriesWriter
from service.io.track_csv import read_track
from service.replay import Replayer, ReplayResult
from service.scoring import score
from service.startup import Pipeline, build_pipeline

MAX_PROBLEMS_PRINTED = 20
MAX_TRUTH_BYTES = 64 * 1024 * 1024
"""A truth file is about 400 bytes per maneuver: 64 MiB is 160,000 maneuvers."""


def add_subparser(sub: Any) -> None:
    """Register the command."""
    p = sub.add_parser(
        "replay",
        help="run recorded CAN logs through the daemon's decoder, estimator and encoder",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    p.add_argument("logs", type=Path, nargs="*", metavar="LOG",
                   help="CAN logs, replayed in order as one stream")
    add_config_option(p, "the configuration of the car that recorded the logs (role mapping, "
                      "vehicle, estimator)")
    p.add_argument("--events", type=Path, metavar="FILE.jsonl", help="write maneuver events")
    p.add_argument("--series", "--csv", dest="series", type=Path, metavar="SERIES.csv",
                   help="write the estimator's per-sample series (velocity, acceleration, "
                   "force, slip, µ, k: its output, not wheel-speed samples for estimate; "
                   "--csv is the former name)")
    p.add_argument("--output-log", type=Path, metavar="FILE",
                   help="write the published RoadFriction frames (format from the suffix)")
    p.add_argument("--report", type=Path, metavar="DIR", help="write figures and index.md")
    p.add_argument("--realtime", action="store_true", help="pace frames by their timestamps")
    p.add_argument("--state", type=Path, metavar="FILE", help="start from this calibration")
    p.add_argument("--save-state", type=Path, metavar="FILE",
                   help="write the calibration reached at the end")
    p.add_argument("--channel", type=_channel_arg, metavar="NAME",
                   help="replay only this channel of the logs (can0; 0, 1, ... in .asc/.blf "
                   "as python-can numbers them); default: every channel, with a warning when "
                   "mapped IDs come on several")
    p.add_argument("--no-filter", action="store_true",
                   help="parse every frame, not only the mapped IDs (the daemon's kernel "
                   "filter passes only those; the result is the same)")
    p.add_argument("--truth", type=Path, metavar="TRUTH.json",
                   help="score the vehicle verdicts against a simulator truth file "
                   "(roadfriction simulate --truth): confusion matrix per tier, dangerous "
                   "errors, coverage")
    p.add_argument("--vehicle", metavar="NAME", type=_vehicle_arg,
                   help="the vehicle's name in the events and their stable ids (default: the "
                   "configuration file's name without its suffix)")
    p.add_argument("--track", type=Path, metavar="TRACK.csv",
                   help="a GNSS position track recorded beside the logs (columns t, lat_deg, "
                   "lon_deg[, fix], the logs' clock): each event gets the position at its "
                   "middle")
    fleet = p.add_argument_group(
        "fleet archive", "replay a fleet's archive instead of LOG...: each vehicle's logs in "
        "time order in one task, vehicles in parallel; events to a Parquet dataset "
        "partitioned by vehicle (the fleet extra)")
    fleet.add_argument("--manifest", type=Path, metavar="FLEET.csv",
                       help="the archive: a CSV with columns vehicle, log, config[, track] "
                       "(paths relative to the manifest)")
    fleet.add_argument("--out", type=Path, metavar="DATASET",
                       help="the events dataset directory (with --manifest)")
    fleet.add_argument("--jobs", type=_jobs_arg, default=None, metavar="N",
                       help="local worker processes (default: the number of CPUs)")
    fleet.add_argument("--scheduler", metavar="tcp://HOST:8786",
                       help="run on this Dask distributed scheduler instead of local processes")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--no-progress", action="store_true", help="never draw the progress line")
    p.set_defaults(func=run)


def _channel_arg(text: str) -> str:
    """``--channel``: a channel name as python-can gives it (no blanks, not empty)."""
    if not text or text != text.strip() or any(c.isspace() for c in text):
        raise argparse.ArgumentTypeError(f"not a channel name: {text!r}")
    return channel_name(text)


def _jobs_arg(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if not 1 <= n <= 1024:
        raise argparse.ArgumentTypeError(f"not a number of processes (1-1024): {text!r}")
    return n


def _vehicle_arg(text: str) -> str:
    """``--vehicle``: a name of 1-64 letters, digits, ``-``, ``_`` or ``.`` (it names a
    dataset partition and an MQTT topic level)."""
    if not vehicle_name_ok(text):
        raise argparse.ArgumentTypeError(
            f"not a vehicle name: {text!r} (1-64 letters, digits, '-', '_', '.')")
    return text


def summary_dict(pipe: Pipeline, res: ReplayResult) -> dict[str, Any]:
    """The end-of-run summary (also the report's summary table)."""
    proc = pipe.processor
    d = proc.decoder.stats
    est = proc.estimator
    classes: dict[str, int] = {}
    for e in res.vehicle_events:
        classes[e["friction_class"]] = classes.get(e["friction_class"], 0) + 1
    implausible = sum(1 for e in res.vehicle_events if not e["plausible"])
    # One line per kind of problem, with the first message of that kind.
    firsts: dict[str, str] = {}
    counts: dict[str, int] = {}
    for e in res.vehicle_events:
        if not e["plausible"] and e["problem"]:
            kind = e["problem_kind"] or e["problem"]
            firsts.setdefault(kind, e["problem"])
            counts[kind] = counts.get(kind, 0) + 1
    causes = {firsts[k]: counts[k] for k in firsts}
    changes = sum(1 for e in res.vehicle_events if e["tyre_change"])
    span = (res.last_t - res.first_t) if res.first_t is not None and res.last_t else 0.0
    return {
        "files": res.files,
        "frames_read": res.frames,
        "log_time_s": round(span, 3),
        "elapsed_s": round(res.elapsed_s, 3),
        "frames_per_s": round(res.frames / res.elapsed_s) if res.elapsed_s > 0 else None,
        "log_problems": res.problem_count,
        "mapped_accepted": d.accepted,
        "ignored_unmapped": d.ignored,
        "channel": res.channel,
        "ignored_other_channel": sum(res.other_channel.values()),
        "other_channels": dict(sorted(res.other_channel.items())),
        "mapped_by_channel": dict(sorted(res.mapped_by_channel.items())),
        "dropped": dict(sorted(d.dropped.items())),
        "invalid_values": dict(sorted(d.invalid_values.items())),
        "counter_events": dict(sorted(d.counter_events.items())),
        "error_frames": d.error_frames,
        "timestamp_backwards": d.timestamp_backwards,
        "samples": d.samples,
        "filter_restarts": dict(sorted(est.restarts.items())),
        "resampling": dict(sorted(est.resampling.items())),
        "maneuvers": len(res.vehicle_events),
        "maneuver_classes": dict(sorted(classes.items())),
        "wheel_maneuvers": len(res.events),
        "implausible_maneuvers": implausible,
        "implausible_causes": causes,
        "tyre_changes": changes,
        "published_frames": proc.stats.frames,
        "published_spontaneous": proc.stats.spontaneous,
        "published_classes": dict(sorted(proc.stats.by_class.items())),
        "published_qualifiers": dict(sorted(proc.stats.by_qualifier.items())),
        "k_star": round(est.verdict().k_star, 3),
        "k_star_source": est.verdict().k_star_source,
    }


def _fmt_counts(counts: dict[str, int]) -> str:
    return ", ".join(f"{k} {v:,}" for k, v in counts.items()) or "none"


def print_summary(s: dict[str, Any]) -> None:
    """Human-readable summary on stdout."""
    rate = f" ({s['frames_per_s']:,} frames/s)" if s["frames_per_s"] else ""
    print(f"replayed {s['files']} file(s): {s['frames_read']:,} frames, "
          f"{s['log_time_s']:.1f} s of log in {s['elapsed_s']:.2f} s{rate}")
    print(f"  mapped frames accepted {s['mapped_accepted']:,}, unmapped ignored "
          f"{s['ignored_unmapped']:,}, log problems {s['log_problems']:,}")
    if s["channel"] is not None:
        print(f"  channel {s['channel']}: other channels ignored "
              f"{s['ignored_other_channel']:,} ({_fmt_counts(s['other_channels'])})")
    elif len(s["mapped_by_channel"]) > 1:
        print(f"  mapped frames by channel: {_fmt_counts(s['mapped_by_channel'])}")
    print(f"  dropped frames: {_fmt_counts(s['dropped'])}")
    print(f"  invalid values: {_fmt_counts(s['invalid_values'])}")
    if s["counter_events"] or s["error_frames"] or s["timestamp_backwards"]:
        print(f"  counter events: {_fmt_counts(s['counter_events'])}; error frames "
              f"{s['error_frames']:,}; timestamps backwards {s['timestamp_backwards']:,}")
    print(f"  samples {s['samples']:,}; filter restarts: {_fmt_counts(s['filter_restarts'])}; "
          f"resampling: {_fmt_counts(s['resampling'])}")
    print(f"  maneuvers {s['maneuvers']:,}: {_fmt_counts(s['maneuver_classes'])} "
          f"({s['wheel_maneuvers']:,} wheel maneuvers)")
    if s["implausible_maneuvers"] or s["tyre_changes"]:
        print(f"  implausible maneuvers {s['implausible_maneuvers']:,}; changes of tyre "
              f"detected {s['tyre_changes']:,}")
    for cause, n in s["implausible_causes"].items():
        print(f"roadfriction: warning: {n} maneuver(s) without a verdict, implausible inputs: "
              f"{cause}", file=sys.stderr)
    print(f"  published {s['published_frames']:,} RoadFriction frames "
          f"({s['published_spontaneous']:,} on class change): "
          f"{_fmt_counts(s['published_classes'])}; qualifiers "
          f"{_fmt_counts(s['published_qualifiers'])}")
    print(f"  k* {s['k_star']:.2f} ({s['k_star_source']})")


def _load_truth(path: Path) -> list[dict[str, Any]]:
    """The maneuver records of a truth file; a file that is not one is bad input (65)."""
    try:
        data = read_input(path, MAX_TRUTH_BYTES, "a truth file")
    except InputFileError as exc:
        raise InputDataError(f"--truth {exc}") from None
    try:
        doc = json.loads(data.decode("utf-8"))
        maneuvers = doc["maneuvers"]
        for m in maneuvers:
            for key in ("t_start", "t_end", "mu_max"):
                float(m[key])
            str(m["surface"])
            bool(m["lubricated"])
    except (UnicodeDecodeError, ValueError, KeyError, TypeError) as exc:
        raise InputDataError(
            f"--truth {path}: not a truth file of roadfriction simulate ({exc})"
        ) from None
    return list(maneuvers)


def print_score(s: dict[str, Any], name: str) -> None:
    """The score against the truth, human-readable."""
    rate = s["misclassified_rate"]
    cov = s["coverage"]
    print(f"  against {name}: {s['maneuvers']} maneuvers, {s['classified']} with a verdict, "
          f"misclassified {s['misclassified']} ("
          f"{'-' if rate is None else f'{100 * rate:.1f} %'}), dangerous {s['dangerous']}, "
          f"coverage {'-' if cov is None else f'{100 * cov:.1f} %'}")
    for basis, row in s["by_basis"].items():
        print(f"    {basis:<12} {row['verdicts']:4d} verdicts, {row['wrong']} wrong, "
              f"{row['dangerous']} dangerous")
    for surface, counts in sorted(s["confusion"].items()):
        cells = ", ".join(f"{k} {v}" for k, v in counts.items())
        print(f"    {surface:<6} {cells}")
    if s["wrong_after_change"]:
        print(f"    wrong in the brakes after each change of tyre: {s['wrong_after_change']}")


SINGLE_ONLY = ("events", "series", "output_log", "report", "state", "save_state", "track",
               "truth", "channel", "vehicle")
"""Options of a replay of LOG... that an archive replay does not take."""


def run(args: argparse.Namespace) -> int:
    """Replay the logs and write the requested outputs."""
    if args.manifest is not None:
        if args.logs:
            raise UsageError("--manifest replays the logs it lists: give no LOG as well")
        given = [f"--{name.replace('_', '-')}" for name in SINGLE_ONLY
                 if getattr(args, name) not in (None, False)]
        if given:
            raise UsageError(f"--manifest does not take {', '.join(given)} (each vehicle's "
                             "events go to the --out dataset)")
        from service.cli.replay_archive import run_archive_command

        return run_archive_command(args)
    if not args.logs:
        raise UsageError("nothing to replay: give LOG... or --manifest FLEET.csv")
    given = [f"--{n}" for n in ("out", "jobs", "scheduler") if getattr(args, n) is not None]
    if given:
        raise UsageError(f"{', '.join(given)}: only with --manifest")
    if args.report is not None:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise UsageError(
                "--report needs matplotlib: pip install 'roadfriction[plot]'"
            ) from None
    config, config_file, config_given = load_cli_config(args)
    truth = _load_truth(args.truth) if args.truth is not None else None
    pipe = build_pipeline(
        config, config_file, state_path=args.state, use_state=args.state is not None
    )
    if args.state is not None and not pipe.startup.state_restored:
        raise InputDataError(f"--state {args.state}: no such calibration state file")
    check_paths(args, pipe)
    track = None
    if args.track is not None:
        track, track_problems = read_track(args.track)
        for line in track_problems[:MAX_PROBLEMS_PRINTED]:
            print(f"roadfriction: {line}: skipped", file=sys.stderr)
        if len(track_problems) > MAX_PROBLEMS_PRINTED:
            print(f"roadfriction: … {len(track_problems) - MAX_PROBLEMS_PRINTED:,} more "
                  f"unusable track lines", file=sys.stderr)
    vehicle = args.vehicle or vehicle_from_config(config_path(args)[0])
    progress = Progress("replay", stream=sys.stderr)
    if args.no_progress:
        progress.enabled = False
    names = [str(p) for p in args.logs]
    with ExitStack() as stack:
        output_log = None
        if args.output_log is not None:
            output_log = cast("MessageWriter", GuardedOutput(open_log_writer(args.output_log),
                                                              f"--output-log {args.output_log}"))
            stack.callback(output_log.stop)
        events = None
        if args.events is not None:
            events = EventsWriter(open_text_output(args.events, "--events"))
            stack.callback(events.__exit__, None, None, None)
        series = None
        if args.series is not None:
            series = TimeseriesWriter(open_text_output(args.series, "--series"),
                                      config.estimator.braking.braked_wheels)
            stack.callback(series.close)
        replayer = Replayer(
            pipe.processor,
            output_log=output_log,
            events=events,
            timeseries=series,
            record=args.report is not None,
            realtime=args.realtime,
            filter_ids=not args.no_filter,
            channel=args.channel,
            vehicle=vehicle,
            track=track,
            progress=(lambda n, i: progress.update(n, names[i])) if progress.enabled else None,
        )
        try:
            res = replayer.run(args.logs)
        finally:
            progress.close()
    problems = res.problems
    if res.fatal is not None and problems and str(res.fatal).startswith(str(problems[-1])):
        problems = problems[:-1]  # the damage that stopped reading: said once, not "skipped"
    shown = problems[:MAX_PROBLEMS_PRINTED]
    for problem in shown:
        print(f"roadfriction: {problem}: skipped", file=sys.stderr)
    hidden = res.problem_count - (len(res.problems) - len(problems)) - len(shown)
    if hidden > 0:
        print(f"roadfriction: … {hidden:,} more unreadable lines", file=sys.stderr)
    no_match = channel_warnings(res)
    summary = summary_dict(pipe, res)
    if truth is not None:
        summary["truth"] = score(truth, res.vehicle_events).to_json_dict()
    if args.report is not None and replayer.recording is not None:
        from service.report import write_report

        index = write_report(args.report, replayer.recording, summary,
                             title=f"roadfriction replay of {', '.join(names)}")
        summary["report"] = str(index)
    if args.save_state is not None:
        write_state(args.save_state, pipe.processor.estimator.calibration_payload())
    if args.json:
        print(json.dumps(summary))
    else:
        print_summary(summary)
        if "truth" in summary:
            print_score(summary["truth"], str(args.truth))
        if "report" in summary:
            print(f"  report: {summary['report']}")
    code = 0
    nothing = None if no_match is not None or res.fatal is not None else nothing_estimated(
        res.frames, pipe.processor.decoder.stats, pipe.mapping, config_file, config_given)
    if nothing is not None:
        print(f"roadfriction: warning: {', '.join(names)}: {nothing}", file=sys.stderr)
        code = EX_NOINPUT
    if no_match is not None:
        print(f"roadfriction: {no_match}", file=sys.stderr)
        code = EX_USAGE
    if res.fatal is not None:
        print(f"roadfriction: {res.fatal}", file=sys.stderr)
        return res.fatal.exit_code
    return code


REPORT_FILES = ("index.md",)
REPORT_SUFFIXES = (".png",)
"""What ``--report DIR`` writes into DIR (``service.report``: ``index.md`` and the figures)."""


def check_paths(args: argparse.Namespace, pipe: Pipeline) -> None:
    """Refuse, before any output is opened, an output that would destroy an input or another
    output, or replace what is not a regular file (:mod:`service.io.paths`; OutputError, 73)."""
    guard = PathGuard()
    for log in args.logs:
        guard.input(log, "input log")
    guard.input(config_path(args)[0], "configuration")
    guard.input(pipe.mapping.database.path, "DBC")
    guard.input(pipe.output.database.path, "output DBC")
    guard.input(args.state, "--state")
    guard.input(args.track, "--track")
    guard.output(args.output_log, "--output-log")
    guard.output(args.events, "--events")
    guard.output(args.series, "--series")
    guard.output(args.save_state, "--save-state", OutputKind.REPLACE, may_be="--state")
    guard.output_directory(args.report, "--report", REPORT_FILES, REPORT_SUFFIXES)
    if args.save_state is not None:
        check_replaceable(args.save_state)  # README.md: refused now, not after the replay


def channel_warnings(res: ReplayResult) -> str | None:
    """Print the channel warnings on stderr (one line each); return the error to report at
    the end when ``--channel`` matched no frame at all (``None`` otherwise).

    * without ``--channel``, mapped frames on more than one channel: several buses were
      replayed as one (mirrored frames look like repeated counters, one bus's values
      interleaved with another's);
    * with ``--channel``, frames without a channel were kept.
    """
    mixed = res.mixed_channels
    if mixed:
        busiest = max((k for k in mixed if k != NO_CHANNEL), key=lambda k: mixed[k])
        print(f"roadfriction: warning: mapped frames came on {len(mixed)} channels and were "
              f"replayed as one bus ({_fmt_counts(mixed)}); the daemon reads one interface: "
              f"select one with --channel (e.g. --channel {busiest})", file=sys.stderr)
    if res.channel is None:
        return None
    if res.unnamed_channel:
        print(f"roadfriction: warning: --channel {res.channel}: {res.unnamed_channel:,} "
              f"frames carry no channel (their log format records none) and were replayed",
              file=sys.stderr)
    if res.channel_passed == 0 and res.other_channel:
        return (f"--channel {res.channel}: no frame of the logs is on that channel "
                f"(frames per channel: {_fmt_counts(dict(sorted(res.other_channel.items())))})")
    return None
