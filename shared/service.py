"""The frame every service process shares: parse the standard flags, open a session, run, close.

A service object takes (session, cfg, log), runs its loop with ``run(stop)`` (or another loop
given), and offers ``stats()`` and ``close()``; ``serve`` always closes it and returns the final
stats, logged with the config it ran with.
"""
import argparse
import logging

import zenoh

from shared.config import add_config_args, as_dict, config_from_args
from shared.runtime import install_shutdown, raise_priority, setup_logging
from shared.zenoh_cli import add_zenoh_args, zenoh_config_from_args


def serve(conf: zenoh.Config, cfg, log: logging.Logger, name: str, make, stop, loop=None, nice: int = 0) -> dict:
    """Run one service: make(session) builds it, loop(service, stop) runs it (default service.run)."""
    raise_priority(nice, log)  # before Zenoh starts its threads: they inherit it
    with zenoh.open(conf) as session:
        service = make(session)
        log.info("%s up: %s", name, as_dict(cfg))
        try:
            (loop or (lambda s, st: s.run(st)))(service, stop)
        finally:
            stats = service.stats()
            service.close()
            log.info("%s stopped: %s", name, stats)
        return stats


def parse(prog: str, description: str, config_cls, argv=None, logger=None, epilog=None, extra=None):
    """Standard flags (Zenoh, the config dataclass, --log-level) -> (args, cfg, zenoh config, log, stop).

    logger(args) names the log (default: prog); extra(parser) adds flags of the program's own."""
    parser = argparse.ArgumentParser(prog=prog, description=description, epilog=epilog)
    add_zenoh_args(parser)
    add_config_args(parser, config_cls)
    parser.add_argument("--log-level", default="INFO")
    if extra is not None:
        extra(parser)
    args = parser.parse_args(argv)
    log = setup_logging(logger(args) if logger else prog, args.log_level)
    return args, config_from_args(config_cls, args), zenoh_config_from_args(args), log, install_shutdown()
