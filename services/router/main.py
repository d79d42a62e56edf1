"""Zenoh router ("hub"): a pure-Python process in router mode that peers and clients connect to.

There is no zenohd binary here (notes/zenoh.md). On one machine peers meet through it and then
link directly by gossip; across machines, clients route through it.
"""
import argparse

import zenoh

from shared import keys
from shared.runtime import install_shutdown, setup_logging
from shared.zenoh_cli import DEFAULT_ZENOH_CONFIG, add_zenoh_args, zenoh_config_from_args

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def run(conf: zenoh.Config, stop, log) -> None:
    with zenoh.open(conf) as session:
        token = session.liveliness().declare_token(keys.alive("hub", "router"))
        log.info("router up, zid %s", session.info.zid())
        while not stop.wait(0.5):
            pass
        token.undeclare()
        log.info("router stopped")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="ahl-router", description=__doc__.splitlines()[0])
    add_zenoh_args(parser)
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args(argv)
    if args.mode is None:
        args.mode = "router"
    if args.config == str(DEFAULT_ZENOH_CONFIG):
        # The loopback peer file is written for the peers: the hub listens where they connect.
        # A router config of its own (deploy/zenoh/multihost, secure) keeps its endpoints.
        if args.listen is None:
            args.listen = [DEFAULT_LISTEN]
        if args.connect is None:
            args.connect = []
    log = setup_logging("router", args.log_level)
    run(zenoh_config_from_args(args), install_shutdown(), log)


if __name__ == "__main__":
    main()
