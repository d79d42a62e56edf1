"""Fixtures for integration tests: a loopback Zenoh hub on a free port, service processes, a session."""
import pytest
import zenoh

from lab.harness import ServiceProcess, free_port, wait_port
from shared.zenoh_cli import DEFAULT_ZENOH_CONFIG, zenoh_config


@pytest.fixture
def hub(tmp_path):
    """A router on 127.0.0.1:<free port>; yields the endpoint every process connects to."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = ServiceProcess("services.router", "--listen", endpoint, log_dir=tmp_path)
    wait_port(port)
    yield endpoint
    router.stop()


@pytest.fixture
def services(tmp_path, hub):
    """Start services connected to the hub; all are stopped at teardown and their logs shown on failure."""
    started = []

    def start(module, *args, name=None):
        p = ServiceProcess(module, "--connect", hub, *args, log_dir=tmp_path, name=name)
        started.append(p)
        return p

    yield start
    for p in started:
        p.stop()
    for p in started:
        print(f"----- {p.name} log -----\n{p.output()[-3000:]}")


@pytest.fixture
def session(hub):
    conf = zenoh_config(DEFAULT_ZENOH_CONFIG, connect=[hub])
    with zenoh.open(conf) as s:
        yield s
