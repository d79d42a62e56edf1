"""Offline work: training, the results report, hand-guiding experiments, the process harness and
fixtures that tests and benchmarks share. Nothing here is a service; services never import lab/."""
import shared  # noqa: F401,E402  (its environment set-up comes first)

from shared.config import add_config_args, config_from_args  # noqa: E402


def add_other_config_args(parser, cls) -> None:
    """shared.config.add_config_args (no --settings) for the fields of cls that have no flag in parser
    yet: a CLI first adds the flags that keep a name, choices or action of their own (dest = the
    field's name, default = the field's), then this adds the rest; config_from_args reads them all."""
    add_config_args(parser, cls, settings_flag=False, exclude={a.dest for a in parser._actions})


def config_or_exit(parser, cls, args):
    """cls built from parsed args (shared.config.config_from_args); a value the config refuses exits
    as argparse's own errors do (status 2, the message on stderr)."""
    try:
        return config_from_args(cls, args)
    except ValueError as e:
        parser.error(str(e))
