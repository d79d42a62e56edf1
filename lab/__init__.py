"""Offline work: training, the results report, hand-guiding experiments, the process harness and
fixtures that tests and benchmarks share. Nothing here is a service; services never import lab/."""
import shared  # noqa: F401,E402  (its environment set-up comes first)

import dataclasses  # noqa: E402
import typing  # noqa: E402

from shared.config import add_config_args  # noqa: E402


def add_other_config_args(parser, cls) -> None:
    """shared.config.add_config_args (no --settings) for the fields of cls that have no flag in parser
    yet: a CLI first adds the flags that keep a name, choices or action of their own (dest = the
    field's name, default = the field's), then this adds the rest; config_from_args reads them all."""
    taken = {a.dest for a in parser._actions}
    hints = typing.get_type_hints(cls)
    rest = [(f.name, hints[f.name], dataclasses.field(default=f.default, default_factory=f.default_factory,
                                                       metadata=f.metadata))
            for f in dataclasses.fields(cls) if f.name not in taken]
    add_config_args(parser, dataclasses.make_dataclass(cls.__name__, rest, frozen=True), settings_flag=False)
