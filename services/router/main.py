"""Zenoh router ("hub"): a pure-Python process in router mode that peers and clients connect to.

There is no zenohd binary here (notes/zenoh.md). On one machine peers meet through it and then
link directly by gossip; across machines, clients route through it.
"""
from dataclasses import dataclass

import zenoh

from shared.ports import ROUTER
from shared.service import Service, parse, serve
from shared.zenoh_cli import DEFAULT_ZENOH_CONFIG, zenoh_config_from_args

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


@dataclass(frozen=True)
class RouterConfig:
    """The router has no settings of its own: its endpoints are Zenoh flags or its Zenoh config."""
    SECTION = "router"


class Router(Service):
    name = "router"

    def __init__(self, session: zenoh.Session, cfg: RouterConfig, log):
        super().__init__(session, cfg, log, ROUTER["alive"].at(), None)
        log.info("router zid %s", session.info.zid())

    def run(self, stop) -> None:
        while not stop.wait(0.5):
            pass


def main(argv=None) -> None:
    args, cfg, _, log, stop = parse("ahl-router", __doc__.splitlines()[0], RouterConfig, argv, logger=lambda a: "router")
    if args.mode is None:
        args.mode = "router"
    if args.config == str(DEFAULT_ZENOH_CONFIG):
        # The loopback peer file is written for the peers: the hub listens where they connect.
        # A router config of its own (deploy/zenoh/multihost, secure) keeps its endpoints.
        if args.listen is None:
            args.listen = [DEFAULT_LISTEN]
        if args.connect is None:
            args.connect = []
    serve(zenoh_config_from_args(args), cfg, log, "router", lambda session: Router(session, cfg, log), stop)


if __name__ == "__main__":
    main()
