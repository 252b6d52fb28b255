"""``aprmpc track``: one controller tracking a reference in closed loop, with its metrics."""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import sys
import tempfile
import time
from pathlib import Path

from .common import (
    EXIT_FAILURE,
    EXIT_OK,
    Failure,
    UsageError,
    make_parser,
    run_main,
    say,
    verbosity,
)

PROG = "aprmpc track"

DETAILS = """
The run is described by a configuration: the robot, the controller and its options, the
scenario (how the plant differs from the model), the plant's settings, the reference,
the duration, Ts, seed and start state. Defaults come first, then --from-record, then
--config, then the options below, then each --set in order. A TOML file holds any part of
it; --print-config prints the whole configuration with every option at its value. Every
field of the controller's settings (e.g. MPCSettings), of PlantConfig and of the scenario
is an option: --set controller.Np=20, --set controller.qp.eps_abs=1e-8,
--set plant.viscous=1.5, --set scenario.mass_factor=1.5, --set robot.gravity=9.81.

The run record is written to OUT/NAME while the run goes, one chunk of samples at a time:
a killed run keeps every finished chunk, and memory stays that of one chunk however long
the run (so --duration has no upper bound; --plot and --replay load the whole record).
The record holds the resolved configuration, the package versions and the git commit, so
--from-record reruns it exactly.

Exit codes: 0 the run completed, 1 it failed (its record is kept), 2 usage error,
130 interrupted by Ctrl-C (the record is finalised first).
"""

EXAMPLES = """
aprmpc track --controller aprmpc
aprmpc track --controller mpc --scenario peer_task --duration 10 --json mpc.json
aprmpc track --controller aprmpc --robot panda --plot panda.png --out runs/
aprmpc track --config run.toml --set controller.lam=0.1 --set plant.payload_mass=2
aprmpc track --from-record runs/three_link_aprmpc_disturbed_seed0
aprmpc track --controller pid --print-config > pid.toml
"""


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``aprmpc track`` (choices from aprmpc.CONTROLLERS and SCENARIOS)."""
    import aprmpc
    from aprmpc.config import RunSettings
    from aprmpc.config.layers import DEFAULTS
    from aprmpc.records.writer import DEFAULT_CHUNK_SAMPLES

    d = RunSettings()
    dflt = {k: v["name"] for k, v in DEFAULTS.items()}
    p = make_parser(PROG, "Track a joint reference with one controller in closed loop and "
                          "report the metrics.", DETAILS, EXAMPLES)
    g = p.add_argument_group("the run (shortcuts for configuration keys)")
    g.add_argument("--controller", choices=sorted(aprmpc.CONTROLLERS), metavar="NAME",
                   help="controller: " + ", ".join(sorted(aprmpc.CONTROLLERS))
                   + f" (default: {dflt['controller']})")
    g.add_argument("--scenario", choices=list(aprmpc.SCENARIOS), metavar="NAME",
                   help="plant scenario: " + ", ".join(aprmpc.SCENARIOS)
                   + f" (default: {dflt['scenario']})")
    g.add_argument("--robot", metavar="NAME|URDF",
                   help="a known robot (" + ", ".join(aprmpc.KNOWN_ROBOTS)
                   + f") or a URDF file (default: {dflt['robot']})")
    g.add_argument("--duration", type=float, metavar="S",
                   help=f"run length [s] (default: {d.duration:g})")
    g.add_argument("--Ts", type=float, metavar="S",
                   help=f"sampling time [s] (default: {d.Ts:g})")
    g.add_argument("--Np", type=int, metavar="N", help="MPC horizon (controller.Np)")
    g.add_argument("--lam", type=float, metavar="L",
                   help="λ of the paper's eq.-16 law (controller.lam; used with "
                   "--set controller.estimator=\"paper\")")
    g.add_argument("--seed", type=int, metavar="N",
                   help=f"seed of the scenario's random torque (default: {d.seed})")
    g.add_argument("--start", choices=("rest", "reference"),
                   help="start at rest at q_r(0) (default) or on the reference state")
    c = p.add_argument_group("configuration")
    c.add_argument("--config", type=Path, metavar="FILE.toml", action="append", default=[],
                   help="a TOML run configuration (repeatable; later files win)")
    c.add_argument("--set", dest="assignments", metavar="KEY=VALUE", action="append",
                   default=[], help="set one configuration key, e.g. controller.lam=0.1 "
                                    "(repeatable; the value is read as TOML)")
    c.add_argument("--from-record", type=Path, metavar="RECORD",
                   help="start from the configuration of a run record (rerun it)")
    c.add_argument("--print-config", action="store_true",
                   help="print the resolved configuration as TOML and exit")
    c.add_argument("--check", action="store_true",
                   help="build everything, report, and exit without running")
    o = p.add_argument_group("outputs")
    o.add_argument("--json", type=Path, metavar="FILE", help="write the summary JSON here")
    o.add_argument("--plot", type=Path, metavar="FILE.png",
                   help="write a PNG of q, error and torque")
    o.add_argument("--out", type=Path, default=Path("runs"), metavar="DIR",
                   help="folder of the run record (default: runs/)")
    o.add_argument("--name", metavar="NAME",
                   help="name of the run record (default: ROBOT_CONTROLLER_SCENARIO_seedN)")
    o.add_argument("--no-record", action="store_true", help="do not keep the run record")
    o.add_argument("--chunk-samples", type=int, default=DEFAULT_CHUNK_SAMPLES, metavar="N",
                   help=f"samples per record chunk (default: {DEFAULT_CHUNK_SAMPLES})")
    o.add_argument("--record-predictions", action="store_true", default=None,
                   help="record the MPC's predicted trajectory at every step")
    o.add_argument("--replay", action="store_true",
                   help="replay the run in meshcat (browser) after it finishes")
    return p


#: flags that are shortcuts of configuration keys
FLAG_KEYS = {"controller": "controller.name", "scenario": "scenario.name",
             "robot": "robot.name", "duration": "duration", "Ts": "Ts", "Np": "controller.Np",
             "lam": "controller.lam", "seed": "seed", "start": "start",
             "record_predictions": "record_predictions"}


def layers_from_args(args: argparse.Namespace) -> list:
    """The configuration layers of the command line: record, files, flags, --set."""
    from aprmpc.config import Layer, load_toml, parse_assignment, set_dotted

    layers = []
    if args.from_record is not None:
        layers.append(Layer(f"record {args.from_record}", record_config(args.from_record)))
    for path in args.config:
        layers.append(Layer(str(path), load_toml(path)))
    flags: dict = {}
    labels = {}
    for attr, key in FLAG_KEYS.items():
        value = getattr(args, attr, None)
        if value is not None:
            set_dotted(flags, key, value)
            labels[key] = "--" + attr.replace("_", "-")
    if flags:
        layers.append(Layer("command line", flags, labels))
    for text in args.assignments:
        key, value = parse_assignment(text)
        data: dict = {}
        set_dotted(data, key, value)
        layers.append(Layer("--set", data, {key: f"--set {key}"}))
    return layers


def record_config(path: Path) -> dict:
    """The resolved configuration a run record holds (RecordError when it has none)."""
    import aprmpc

    if path.is_file():  # a version-1 file
        meta = aprmpc.load_record(path).meta
    else:
        meta = aprmpc.open_record(path).meta
    cfg = meta.get("config")
    if not isinstance(cfg, dict):
        raise aprmpc.RecordError(f"run record {path} holds no run configuration (it was "
                                 "written by aprmpc 0.1 or by aprmpc.run without one); "
                                 "it cannot be rerun")
    return cfg


def summary(meta: dict, record_path: Path | None) -> dict:
    """The --json summary: run identity, the headline metrics, all metrics, configuration."""
    m = meta.get("metrics", {})
    keys = ("rmse", "rmse_tail", "tail_window", "rmse_per_joint", "rmse_tail_per_joint",
            "max_abs_error", "iafv", "effort", "step_time_us", "qp_failures",
            "terminal_relaxations", "constraint_violations")
    return {
        "controller": meta["controller"], "robot": meta["robot"],
        "scenario": meta["scenario"]["name"], "seed": meta["seed"], "Ts": meta["Ts"],
        "duration": meta["duration"], "status": meta["status"],
        **{k: m.get(k) for k in keys},
        "settings": meta["controller_settings"],
        "metrics": m, "config": meta.get("config"), "versions": meta.get("versions"),
        "git": meta.get("git"), "record": None if record_path is None else str(record_path),
    }


def print_table(out: dict) -> None:
    """The summary as an aligned two-column table on stdout."""
    st = out["step_time_us"] or {}
    rows = [("controller", out["controller"]), ("robot", out["robot"]),
            ("scenario", out["scenario"]), ("status", out["status"])]
    if out.get("rmse") is not None:
        rows += [
            ("RMSE [rad]", f"{out['rmse']:.3e}"),
            (f"RMSE tail {out['tail_window'][0]:g}-{out['tail_window'][1]:g} s [rad]",
             f"{out['rmse_tail']:.3e}"),
            ("RMSE per joint [rad]", " ".join(f"{v:.2e}" for v in out["rmse_per_joint"])),
            ("max |error| [rad]", f"{out['max_abs_error']:.3e}"),
            ("IAFV [N·m]", f"{out['iafv']:.4g}"),
            ("step time median / p99 [µs]", f"{st['median']:.0f} / {st['p99']:.0f}"),
            ("QP failures (fallback)", str(out["qp_failures"])),
            ("terminal-set relaxations", str(out["terminal_relaxations"])),
            ("constraint violations", str(out["constraint_violations"])),
        ]
    if out.get("record"):
        rows.append(("run record", out["record"]))
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")


def _check_output(path: Path | None, flag: str) -> None:
    if path is None:
        return
    if path.is_dir():
        raise UsageError(f"{flag} {path} is a folder, not a file")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise UsageError(f"{flag} {path}: {parent} is a file, not a folder")
            break


def _check_memory(args, built) -> None:
    """--plot and --replay load the whole record: refuse runs too long for memory."""
    from aprmpc.sim.runner import bytes_per_sample
    from aprmpc.system_info import available_memory

    if not (args.plot or args.replay):
        return
    need = built.samples * bytes_per_sample(built.robot, None)
    avail = available_memory()
    if avail is not None and need > 0.5 * avail:
        flag = "--plot" if args.plot else "--replay"
        raise UsageError(f"{flag} needs the whole record in memory: {built.samples} samples, "
                         f"about {need / 2**30:.3g} GiB, more than half the "
                         f"{avail / 2**30:.3g} GiB available; run without it and plot a "
                         "part of the record")


def _run(args: argparse.Namespace, argv: list[str]) -> int:
    from aprmpc.config import build_run, compose, dumps_toml
    from aprmpc.exceptions import ConfigError

    if args.chunk_samples < 1:
        raise UsageError(f"--chunk-samples must be >= 1, got {args.chunk_samples}")
    _check_output(args.json, "--json")
    _check_output(args.plot, "--plot")
    config = compose(layers_from_args(args))  # its ConfigErrors carry their label
    try:
        built = build_run(config)
    except ConfigError as exc:
        raise UsageError(f"{exc.label or config.label(exc.key)}: {exc.message}") from exc
    if args.print_config:
        sys.stdout.write(dumps_toml(built.resolved))
        return EXIT_OK
    if args.check:
        say(args, f"configuration OK: {built.robot.name}, controller "
                  f"{built.resolved['controller']['name']}, scenario "
                  f"{built.resolved['scenario']['name']}, {built.samples} samples of "
                  f"Ts = {built.settings.Ts:g} s")
        return EXIT_OK
    _check_memory(args, built)
    r = built.resolved
    name = args.name or (f"{built.robot.name}_{r['controller']['name']}_"
                         f"{r['scenario']['name']}_seed{r['seed']}")
    if not name or "/" in name or name in (".", ".."):
        raise UsageError(f"--name must be a plain file name, got {name!r}")
    tmp = None
    if args.no_record:
        tmp = Path(tempfile.mkdtemp(prefix="aprmpc-track-"))
        path = tmp / name
    else:
        if args.out.exists() and not args.out.is_dir():
            raise UsageError(f"--out {args.out} is a file, not a folder")
        path = args.out / name
        if args.from_record is not None and path.resolve() == args.from_record.resolve():
            path = args.out / f"{name}_rerun"
    try:
        return _execute(args, argv, built, path, None if tmp else path)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def _execute(args, argv: list[str], built, path: Path, shown_path: Path | None) -> int:
    import logging

    import aprmpc
    from aprmpc.records.atomic import write_text
    from aprmpc.records.writer import check_replaceable

    log = logging.getLogger("aprmpc.cli.track")
    try:
        check_replaceable(path)
    except aprmpc.RecordError as exc:
        raise UsageError(f"--out/--name: {exc}") from exc
    meta = {**built.meta(), "command": "aprmpc track " + shlex.join(argv)}
    started = time.perf_counter()

    def progress(chunks: int, samples: int) -> None:
        log.info("%d of %d samples (%d chunks) written, %.1f s", samples, built.samples,
                 chunks, time.perf_counter() - started)

    interrupted = None
    try:
        stored = aprmpc.run_streamed(built.controller, built.plant, built.settings.duration,
                                     path, x0=built.x0, t0=built.settings.t0, meta=meta,
                                     record_predictions=built.settings.record_predictions,
                                     chunk_samples=args.chunk_samples, on_chunk=progress)
    except KeyboardInterrupt as exc:  # the record was finalised before re-raising
        interrupted = exc
        stored = aprmpc.open_record(path)
    out = summary(stored.meta, shown_path)
    if args.json:
        write_text(args.json, json.dumps(out, indent=2, default=float) + "\n")
    if interrupted is not None:
        raise KeyboardInterrupt(f"interrupted; the record up to then is in {path}"
                                if shown_path is not None else "interrupted") from interrupted
    if args.plot:
        from aprmpc.viz.plotting import plot_record

        r = built.resolved
        plot_record(stored.load(), args.plot, title=f"{built.robot.name} · "
                    f"{r['controller']['name']} · {r['scenario']['name']}")
    if verbosity(args) >= 0:
        print_table(out)
    code = EXIT_OK if stored.meta["status"] == "complete" else EXIT_FAILURE
    if code != EXIT_OK:
        print(f"{PROG}: error: the run did not complete: {stored.meta['status']}",
              file=sys.stderr)
    if args.replay:
        return _replay(args, built.robot, stored.load()) or code
    return code


def _replay(args, robot, record) -> int:
    from aprmpc.viz.replay import Replay

    with Replay(robot, record) as rp:
        url = rp.serve()
        say(args, f"replay at {url}  (Ctrl-C to stop)")
        try:
            while rp.serving:
                time.sleep(0.5)
        except KeyboardInterrupt:
            return EXIT_OK
    raise Failure("the meshcat server stopped; the replay is no longer served")


def main(argv: list[str] | None = None) -> int:
    """Run ``aprmpc track`` with ``argv``; returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    return run_main(PROG, build_parser(), argv, lambda args: _run(args, argv))


if __name__ == "__main__":
    sys.exit(main())
