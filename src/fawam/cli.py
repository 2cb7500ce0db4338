"""The `fawam` command line, the only argparse in the project: tasks, demo, collect, train, eval, reproduce,
serve, run, viz.

Each subcommand's options are the fields of its config dataclass (`add_options`): a field
`max_episodes_per_task: int | None` is `--max-episodes-per-task N`, a bool `progress = True` is
`--progress / --no-progress`, a `Literal[...]` lists its choices, a tuple takes several values; help
texts come from the field's metadata, which may also rename the flag (`flag`), add `aliases` and
make a tuple a repeated flag (`action="append"`: `--task a --task b`; `action="extend"`: `--key a b
--key c`, every value kept). Hyper-parameter overrides of
a preset are added with `optional=True`: not given means "the preset's value".
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints

from fawam.demo import DemoCommand

# ---- options from dataclasses ----------------------------------------------------------------------


def _unwrap_optional(tp):
    if get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def add_options(parser, cls, seen: set, optional: bool = False, skip=(), title: str | None = None) -> None:
    """Add one option per init field of the dataclass `cls` to `parser` (or a group named `title`).
    `seen` holds the destinations already added: a field two configs share (seed, lr) is one option.
    `optional`: every default is None ("not given"), the help names the dataclass default."""
    target = parser.add_argument_group(title) if title else parser
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init or f.name in skip or f.name in seen:
            continue
        seen.add(f.name)
        flags = ["--" + f.metadata.get("flag", f.name.replace("_", "-")), *f.metadata.get("aliases", ())]
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = None
        tp = _unwrap_optional(hints[f.name])
        help_ = f.metadata.get("help", "")
        if optional:
            help_ = f"{help_} (default: the preset's; {default})".strip()
        elif default is not None and not isinstance(default, bool):
            help_ = f"{help_} (default {default})".strip()
        kw: dict[str, Any] = {"dest": f.name, "default": None if optional else default, "help": help_}
        origin = get_origin(tp)
        if tp is bool:
            kw["action"] = argparse.BooleanOptionalAction
        elif origin is Literal:
            kw.update(choices=get_args(tp), type=type(get_args(tp)[0]))
        elif origin in (tuple, list) or tp in (tuple, list):
            args = [a for a in get_args(tp) if a is not Ellipsis]
            kw["type"] = args[0] if args else float
            action = f.metadata.get("action")
            if action in ("append", "extend"):              # the flag repeated: one value / several each
                if kw["default"] is not None:
                    raise TypeError(f"{cls.__name__}.{f.name}: a repeated option needs the default None")
                kw["action"] = action
            if action != "append":
                kw["nargs"] = "+"
        elif tp in (int, float, str):
            kw["type"] = tp
        else:
            raise TypeError(f"{cls.__name__}.{f.name}: no command-line form for {tp}")
        if "choices" in f.metadata:
            kw["choices"] = tuple(f.metadata["choices"])
        target.add_argument(*flags, **kw)


def options(cls, args: argparse.Namespace, **fixed):
    """The dataclass `cls` from the parsed options (lists become tuples, as the fields declare)."""
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in vars(args).items() if k in names}
    return cls(**{**kw, **fixed})


# ---- subcommands -----------------------------------------------------------------------------------

@dataclass
class VizCommand:
    episode: str = field(default="", metadata={"help": "an episode directory of the store"})
    out: str | None = field(default=None, metadata={"help": "output directory (default: the episode directory)"})


def _cmd_tasks(args) -> int:
    from fawam.sim import TASKS, env_class

    for name, (_, _, _, gym_id) in TASKS.items():
        cls = env_class(name)
        ranges = ", ".join(f"{k} [{lo:.3g}, {hi:.3g}]" for k, (lo, hi) in cls.variation_ranges.items())
        print(f"{name:17s} {gym_id:26s} \"{cls.instruction}\"  variation: {ranges}")
    return 0


def _cmd_demo(args) -> int:
    """A scripted expert on one task, recorded, with video and plot; then FAWAM trained on a cut-down
    budget closing the loop on it (fawam.demo)."""
    from fawam.demo import run_demo

    return run_demo(options(DemoCommand, args))


def _cmd_collect(args) -> int:
    from fawam.collect.command import CollectCommand, InterventionOptions, run

    return run(options(CollectCommand, args), options(InterventionOptions, args))


def _cmd_train(args) -> int:
    from fawam.train.command import TrainCommand, report, run

    cmd = options(TrainCommand, args)
    report(run(cmd, {k: v for k, v in vars(args).items() if v is not None}))
    return 0


def _cmd_eval(args) -> int:
    from fawam.eval.config import EvalCommand
    from fawam.eval.run import INFO_FILE, run_eval
    from fawam.eval.stats import format_table

    cmd = options(EvalCommand, args)
    t0 = time.perf_counter()
    info = run_eval(cmd)
    print(format_table(info))
    print(f"{cmd.out_dir / INFO_FILE} (wall {time.perf_counter() - t0:.1f} s)")
    return 0


def _cmd_reproduce(args) -> int:
    from fawam.reproduce.command import ReproduceCommand, run

    return run(options(ReproduceCommand, args))


def _cmd_serve(args) -> int:
    from fawam.serving.command import ServeCommand, run

    return run(options(ServeCommand, args))


def _cmd_run(args) -> int:
    from fawam.robots.franka.command import RunCommand, run

    return run(options(RunCommand, args))


def _cmd_export_lerobot(args) -> int:
    from fawam.data.lerobot_export import ExportLerobotCommand, export_lerobot

    print(json.dumps(export_lerobot(options(ExportLerobotCommand, args)), indent=2))
    return 0


def _cmd_import_lerobot(args) -> int:
    from fawam.data.lerobot_import import ImportLerobotCommand, import_lerobot

    print(json.dumps(import_lerobot(options(ImportLerobotCommand, args)), indent=2))
    return 0


def _cmd_viz(args) -> int:
    from fawam.data.store import load_episode
    from fawam.data.viz import plot_episode, render_episode_video

    c = options(VizCommand, args)
    ep = load_episode(c.episode)             # a path that is no episode fails here, before any output
    out = Path(c.out) if c.out else ep.path
    print(render_episode_video(ep, out / "episode.mp4"))
    print(plot_episode(ep, out / "wrench.png"))
    return 0


def _command(sub, name: str, help: str, doc: str | None, options: type, func) -> argparse.ArgumentParser:
    """A subcommand whose options are one command dataclass's fields, its module's docstring as its --help."""
    s = sub.add_parser(name, help=help, description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_options(s, options, set())
    s.set_defaults(func=func)
    return s


def build_parser() -> argparse.ArgumentParser:
    from fawam.presets import ResidualTrainConfig, StageConfig
    from fawam.train.command import TrainCommand
    from fawam.train.table import STAGE_TABLE

    p = argparse.ArgumentParser(prog="fawam", description="Force-aware world action models: sim suite, data, "
                                "models, training, runtime.")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("tasks", help="list the tasks of the suite")
    s.set_defaults(func=_cmd_tasks)

    s = sub.add_parser("demo", help="the built-in simulated demo: an expert episode, then FAWAM trained on a "
                       "cut-down budget closing the loop (videos, wrench plot)")
    add_options(s, DemoCommand, set())
    s.set_defaults(func=_cmd_demo)

    from fawam.collect.command import CollectCommand, InterventionOptions

    s = sub.add_parser("collect", help="collect scripted-expert demonstrations (or, with --interventions, "
                                       "policy rollouts corrected by the simulated operator) into an episode store",
                       description=sys.modules["fawam.collect.command"].__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    seen = set()
    add_options(s, CollectCommand, seen)
    add_options(s, InterventionOptions, seen, title="interventions (fawam collect --interventions)")
    s.set_defaults(func=_cmd_collect)

    s = sub.add_parser("train", help=f"train a stage ({', '.join(STAGE_TABLE)}); --evaluate for held-out metrics",
                       description=sys.modules["fawam.train.command"].__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    seen: set = set()
    add_options(s, TrainCommand, seen)
    add_options(s, StageConfig, seen, optional=True, title="stages 0-2 and vla hyper-parameters (override the preset)")
    add_options(s, ResidualTrainConfig, seen, optional=True, title="stage 3 hyper-parameters (override the preset)")
    s.set_defaults(func=_cmd_train)

    from fawam.eval import run as eval_run
    from fawam.eval.config import EvalCommand

    _command(sub, "eval", "closed-loop success rates of a policy (+ corrector) through the runtime, on held-out "
             "evaluation seeds", eval_run.__doc__, EvalCommand, _cmd_eval)

    from fawam.reproduce import command as reproduce_command

    _command(sub, "reproduce", "the paper's experiments in simulation, step by step and resumable (collect, train "
             "every variant, correctors, evaluations), then report.md", reproduce_command.__doc__,
             reproduce_command.ReproduceCommand, _cmd_reproduce)

    from fawam.serving import command as serve_command

    _command(sub, "serve", "serve a policy over a websocket (openpi's protocol) to robot-side clients",
             serve_command.__doc__, serve_command.ServeCommand, _cmd_serve)

    from fawam.robots.franka import command as run_command

    _command(sub, "run", "a policy on a real robot (a Franka through franky-control) through the runtime; "
             "--dry-run prints the first chunk without moving", run_command.__doc__, run_command.RunCommand, _cmd_run)

    from fawam.data import lerobot_export, lerobot_import

    _command(sub, "export-lerobot", "write an episode store as a LeRobot v3.0 dataset", lerobot_export.__doc__,
             lerobot_export.ExportLerobotCommand, _cmd_export_lerobot)

    s = sub.add_parser("import-lerobot", help="read a LeRobot v3.0 dataset with a force/torque feature into an "
                       "episode store", description=lerobot_import.__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("dataset", help="LeRobot v3.0 dataset directory (local)")
    add_options(s, lerobot_import.ImportLerobotCommand, {"dataset"})
    s.set_defaults(func=_cmd_import_lerobot)

    s = sub.add_parser("viz", help="video (three views + wrench trace) and wrench/contact plot of one episode")
    s.add_argument("episode", help="an episode directory of the store")
    add_options(s, VizCommand, {"episode"})
    s.set_defaults(func=_cmd_viz)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"fawam {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        if not hasattr(e, "exit_status"):      # Ctrl-C: Python's own traceback and status
            raise
        print(f"fawam {args.command}: {e}", file=sys.stderr)    # a training stopped by SIGTERM
        return e.exit_status
