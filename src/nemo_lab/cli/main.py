"""``nemo-lab COMMAND key=value ...``: every command of the project, one argument style.

``train`` and ``eval`` are Hydra apps (config groups such as ``data=kitti`` and overrides such
as ``k=20``); every other command takes ``key=value`` pairs checked against its settings
dataclass, so a misspelled key or a wrong type is an error, not ignored. ``nemo-lab COMMAND
--help`` lists a command's settings with an example. Command modules are imported only when
their command runs, so ``--help`` and argument errors answer at once.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import sys
import typing
from collections.abc import Callable, Sequence
from typing import Any

from nemo_lab.core.arguments import is_text_type

# command -> (settings dataclass in nemo_lab.cli.settings, or None for the Hydra apps that parse
# their own overrides; "module:function" run with the settings as keyword arguments; summary)
COMMANDS: dict[str, tuple[str | None, str, str]] = {
    "train": (None, "nemo_lab.run.app:train_main", "train and test one row of a table"),
    "eval": (None, "nemo_lab.run.app:eval_main", "evaluate a trained row (any K, split, data)"),
    "predict": ("PredictSettings", "nemo_lab.run.predict:predict_command", "forecast a video"),
    "export": ("ExportSettings", "nemo_lab.run.export:export_command", "TorchScript / ONNX"),
    "report": ("ReportSettings", "nemo_lab.report.cli:report_command", "runs vs the paper"),
    "replay": ("ReplaySettings", "nemo_lab.run.replay:replay_command", "schedules on curves"),
    "bench": ("BenchSettings", "nemo_lab.bench.command:bench_command", "speed vs baselines"),
    "data synthetic": ("SyntheticSettings", "nemo_lab.data.commands:synthetic", "the world"),
    "data render": ("RenderSettings", "nemo_lab.data.commands:render", "a rendered video"),
    "data kitti": ("KittiSettings", "nemo_lab.data.commands:kitti", "KITTI -> our layout"),
    "data from-video": ("FromVideoSettings", "nemo_lab.data.commands:from_video", "video -> ours"),
    "data validate": ("ValidateSettings", "nemo_lab.data.commands:validate", "check a dataset"),
}
USAGE_ERROR = 2
DATA_ERROR = 1


def _usage() -> str:
    lines = ["usage: nemo-lab COMMAND [key=value ...]   (nemo-lab COMMAND --help)", ""]
    lines += [f"  {name:<18} {summary}" for name, (*_, summary) in COMMANDS.items()]
    lines += ["", "example: nemo-lab train +experiment=rnn_ae"]
    return "\n".join(lines)


def _field_type(hint: Any) -> str:
    return getattr(hint, "__name__", None) or str(hint).replace("typing.", "")


def settings_help(cls: type) -> str:
    """A settings dataclass as help text: its docstring, then every key with type and default."""
    hints = typing.get_type_hints(cls)
    lines = [(cls.__doc__ or "").strip(), "", "settings:"]
    for item in dataclasses.fields(cls):
        if item.default is not dataclasses.MISSING:
            default = repr(item.default)
        elif item.default_factory is not dataclasses.MISSING:
            default = repr(item.default_factory())
        else:
            default = "required"
        lines.append(f"  {item.name}: {_field_type(hints[item.name])} = {default}")
    return "\n".join(lines)


def parse_settings(cls: type, argv: Sequence[str]) -> Any:
    """``key=value`` pairs -> an instance of the settings dataclass ``cls`` (OmegaConf types)."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    loose = [a for a in argv if "=" not in a]
    if loose:
        raise ValueError(f"expected key=value, got {' '.join(loose)}")
    hints = typing.get_type_hints(cls)
    parsed, written = _text_as_written(hints, argv)
    try:
        given = OmegaConf.to_container(OmegaConf.from_dotlist(parsed))
        for key, value in given.items():  # a list setting given one value: a list of one
            if typing.get_origin(hints.get(key)) is list and not isinstance(value, list):
                given[key] = [value]
        given = {key: _home(value) for key, value in {**given, **written}.items()}
        merged = OmegaConf.merge(OmegaConf.structured(cls), given)
        missing = [k for k in merged if OmegaConf.is_missing(merged, k)]
        if missing:
            raise ValueError(f"missing required setting(s): {', '.join(missing)}")
        return OmegaConf.to_object(merged)
    except OmegaConfBaseException as err:  # its first line does not say which setting
        key, first = getattr(err, "full_key", None), str(err).splitlines()[0]
        raise ValueError(f"{key}: {first}" if key else first) from err


def _text_as_written(hints: dict[str, Any], argv: Sequence[str]) -> tuple[list[str], dict]:
    """The pairs for the YAML parser, and the values of text settings (a path, a name, a list
    of them) as written: YAML reads ``out=0014`` as 12, ``12:30`` as 750, ``on`` as true.
    ``null`` is None where the setting may be None; ``'x'`` and ``"x"`` are x."""
    parsed: list[str] = []
    written: dict[str, Any] = {}
    for arg in argv:
        key, _, value = arg.partition("=")
        hint = hints.get(key)
        if is_text_type(hint):
            optional = not isinstance(hint, type)  # ``str | None``
            written[key] = None if optional and value == "null" else _unquoted(value)
        elif typing.get_origin(hint) is list and is_text_type(typing.get_args(hint)[0]):
            inner = value[1:-1] if value.startswith("[") and value.endswith("]") else None
            items = [value] if inner is None else [i for i in inner.split(",") if i.strip()]
            written[key] = [_unquoted(i.strip()) for i in items]
        else:
            parsed.append(arg)
    return parsed, written


def _unquoted(text: str) -> str:
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1]
    return text


def _home(value: Any) -> Any:
    """A path setting beginning with ``~`` (the shell leaves ``key=~/x`` alone in some shells)
    means the home folder, for reading and writing alike: expanded once, here."""
    if isinstance(value, str) and (value == "~" or value.startswith("~/")):
        return os.path.expanduser(value)
    if isinstance(value, list):
        return [_home(v) for v in value]
    return value


def dashed_to_settings(argv: Sequence[str]) -> list[str]:
    """``--key value``, ``--key=value`` and a bare ``--flag`` as ``key=value`` pairs, so module
    entry points such as ``python -m nemo_lab.bench --json F --quick`` take the usual spelling
    of Python tools and still go through the one settings parser; ``--help`` is kept."""
    out: list[str] = []
    rest = list(argv)
    while rest:
        arg = rest.pop(0)
        if not arg.startswith("--") or arg == "--help":
            out.append(arg)
        elif "=" in arg:
            key, value = arg[2:].split("=", 1)
            out.append(f"{key.replace('-', '_')}={value}")
        elif rest and not rest[0].startswith("--") and "=" not in rest[0]:
            out.append(f"{arg[2:].replace('-', '_')}={rest.pop(0)}")
        else:
            out.append(f"{arg[2:].replace('-', '_')}=true")
    return out


# Lightning starts each further DDP process with this process's ``sys.argv``, which a Hydra app
# has set to its overrides alone: the command word is passed on here instead (worker_command).
COMMAND_ENV = "NEMO_LAB_COMMAND"


def worker_command() -> str | None:
    """The Hydra command (train or eval) this process is a DDP worker of, or None."""
    from nemo_lab.core.runfolder import is_ddp_worker

    name = os.environ.get(COMMAND_ENV)
    return name if is_ddp_worker() and name in COMMANDS else None


def _resolve(argv: list[str]) -> tuple[str, list[str]]:
    if len(argv) >= 2 and f"{argv[0]} {argv[1]}" in COMMANDS:
        return f"{argv[0]} {argv[1]}", argv[2:]
    return argv[0], argv[1:]


def _group_usage(group: str) -> str | None:
    """The commands of a group (``nemo-lab data``), or None when ``group`` is none."""
    names = [(n, summary) for n, (*_, summary) in COMMANDS.items() if n.startswith(f"{group} ")]
    if not names:
        return None
    lines = [f"usage: nemo-lab {group} SUBCOMMAND [key=value ...]", ""]
    lines += [f"  {name:<18} {summary}" for name, summary in names]
    return "\n".join([*lines, "", f"(nemo-lab {names[0][0]} --help)"])


def eval_help() -> str:
    """``nemo-lab eval --help``: its settings and examples (Hydra's page lists train's groups)."""
    from nemo_lab.core.runfolder import CONFIG_DIR
    from nemo_lab.run.schema import EvalConfig

    header = [
        line[2:]
        for line in (CONFIG_DIR / "eval.yaml").read_text().splitlines()
        if line.startswith("# ")
    ]
    hints = typing.get_type_hints(EvalConfig)
    lines = [*header, "", "settings (key=value; data=NAME picks a dataset config):"]
    for item in dataclasses.fields(EvalConfig):
        if item.name in ("task_name", "trainer", "paths", "data", "data_changes"):
            continue
        default = "required" if item.default == "???" else repr(item.default)
        lines.append(f"  {item.name}: {_field_type(hints[item.name])} = {default}")
    datasets = sorted(p.stem for p in (CONFIG_DIR / "data").glob("*.yaml"))
    lines.append(f"  data: {' | '.join(datasets)} = the data the checkpoint was trained on")
    lines.append("  data.KEY=VALUE: changes that data (or, after data=NAME, the dataset's own)")
    lines.append("  trainer=cpu | gpu | ddp, paths.log_dir=DIR: as for train")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else USAGE_ERROR
    name, rest = _resolve(argv)
    if name not in COMMANDS and (worker := worker_command()) is not None:
        name, rest = worker, argv
    if name not in COMMANDS and (group := _group_usage(name)) is not None:
        print(group, file=sys.stdout if any(a in ("-h", "--help") for a in rest) else sys.stderr)
        return 0 if any(a in ("-h", "--help") for a in rest) else USAGE_ERROR
    if name == "eval" and any(a in ("-h", "--help") for a in rest):
        print(eval_help())
        return 0
    if name not in COMMANDS:
        print(f"nemo-lab: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return USAGE_ERROR
    settings_name, target, _ = COMMANDS[name]
    if settings_name is None:  # a Hydra app: it parses its own overrides
        os.environ[COMMAND_ENV] = name  # for its DDP workers
        return _load(target)(rest)
    from nemo_lab.cli import settings as all_settings

    settings_cls = getattr(all_settings, settings_name)
    if any(a in ("-h", "--help") for a in rest):
        print(f"nemo-lab {name}: {settings_help(settings_cls)}")
        return 0
    try:
        settings = parse_settings(settings_cls, rest)
    except ValueError as err:
        print(f"nemo-lab {name}: bad arguments: {err}\n(nemo-lab {name} --help)", file=sys.stderr)
        return USAGE_ERROR
    from nemo_lab.core.errors import Interrupted, UserError, describe_error, is_out_of_memory
    from nemo_lab.core.signals import interruptible

    try:
        with interruptible():
            return _load(target)(**dataclasses.asdict(settings))
    except Interrupted as stop:
        print(f"nemo-lab {name}: {stop} (nothing half-written is left)", file=sys.stderr)
        return stop.exit_code
    except (UserError, OSError, MemoryError, RuntimeError) as err:
        if isinstance(err, RuntimeError) and not is_out_of_memory(err):
            raise
        print(f"nemo-lab {name}: {describe_error(err)}", file=sys.stderr)  # not a traceback
        return DATA_ERROR


def _load(target: str) -> Callable[..., int]:
    module, function = target.split(":")
    return getattr(importlib.import_module(module), function)


if __name__ == "__main__":
    raise SystemExit(main())
