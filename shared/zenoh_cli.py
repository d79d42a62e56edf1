"""The standard Zenoh flags of every program, turned into a zenoh.Config in one place."""
import argparse
import json

import zenoh

from shared.config import DEPLOY_DIR

DEFAULT_ZENOH_CONFIG = DEPLOY_DIR / "zenoh" / "loopback.json5"


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("Zenoh")
    g.add_argument("--mode", choices=["peer", "client", "router"], default=None, help="Zenoh mode")
    g.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable; replaces the file's)")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:0 (repeatable; replaces the file's)")
    g.add_argument("--config", default=str(DEFAULT_ZENOH_CONFIG), metavar="FILE",
                   help="Zenoh JSON5 config file (default: deploy/zenoh/loopback.json5)")
    g.add_argument("--no-multicast-scouting", action="store_true", help="disable multicast scouting")


def zenoh_config(config_file=None, mode=None, connect=None, listen=None, no_multicast_scouting=False):
    conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    if mode is not None:
        conf.insert_json5("mode", json.dumps(mode))
    if connect is not None:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if no_multicast_scouting:
        conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def zenoh_config_from_args(args: argparse.Namespace) -> zenoh.Config:
    return zenoh_config(args.config, args.mode, args.connect, args.listen, args.no_multicast_scouting)
