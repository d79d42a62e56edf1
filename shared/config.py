"""Service configuration: frozen dataclasses, overridable from a TOML file and the command line.

Precedence: dataclass defaults < the file given with ``--settings FILE`` (its ``[section]`` named by
the dataclass's SECTION, or the top level) < command-line flags (``--rate-hz 250``). Every dataclass
validates itself in ``__post_init__`` and raises ValueError naming the field.
"""
import argparse
import dataclasses
import tomllib
import typing
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
DEPLOY_DIR = REPO_ROOT / "deploy"


def _parser_for(tp):
    origin = typing.get_origin(tp)
    if origin is tuple:
        (inner, *_) = typing.get_args(tp)
        return lambda s: tuple(inner(x) for x in s.split(",") if x.strip())
    if tp is bool:
        def parse_bool(s):
            low = str(s).lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise argparse.ArgumentTypeError(f"not a boolean: {s!r}")
        return parse_bool
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return _parser_for(args[0])
    return tp


def add_config_args(parser: argparse.ArgumentParser, cls, settings_flag: bool = True, exclude=()) -> None:
    """Add one flag per field of cls (but those named in exclude: the program gives them a flag of
    its own, dest = the field's name), plus --settings FILE (unless settings_flag is False: a second
    config class of the same program shares the first one's --settings)."""
    hints = typing.get_type_hints(cls)
    group = parser.add_argument_group(f"{cls.__name__} settings")
    if settings_flag:
        group.add_argument("--settings", type=Path, default=None,
                           help="TOML file with settings (e.g. one in deploy/config/)")
    for f in dataclasses.fields(cls):
        if f.name in exclude:
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        group.add_argument("--" + f.name.replace("_", "-"), dest=f.name, type=_parser_for(hints[f.name]),
                           # argparse %-formats help strings: a literal % must be doubled
                           default=None, help=f"{f.metadata.get('help', '')} (default: {default})".replace("%", "%%"))


def load_file(cls, path) -> dict:
    with open(path, "rb") as fh:
        data = tomllib.load(fh)
    section = getattr(cls, "SECTION", None)
    if section and section in data and isinstance(data[section], dict):
        data = data[section]
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(k for k, v in data.items() if k not in names and not isinstance(v, dict))
    if unknown:
        raise ValueError(f"{path}: unknown {cls.__name__} settings {unknown}")
    hints = typing.get_type_hints(cls)
    out = {}
    for k, v in data.items():
        if k in names:
            out[k] = tuple(v) if typing.get_origin(hints[k]) is tuple else v
    return out


def explicit_values(cls, args: argparse.Namespace) -> dict:
    """The fields of cls given explicitly: in the --settings file, overridden by the flags."""
    values = {}
    if getattr(args, "settings", None):
        values.update(load_file(cls, args.settings))
    for f in dataclasses.fields(cls):
        v = getattr(args, f.name, None)
        if v is not None:
            values[f.name] = v
    return values


def config_from_args(cls, args: argparse.Namespace):
    """Build cls from defaults, the --settings file and the flags that were given."""
    return cls(**explicit_values(cls, args))


def as_dict(cfg) -> dict:
    return dataclasses.asdict(cfg)


def require(condition: bool, message: str) -> None:
    """Validation helper for __post_init__."""
    if not condition:
        raise ValueError(message)
