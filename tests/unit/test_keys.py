import pytest

from shared import keys


def test_namespace_per_sampler():
    assert keys.sim_state("s0") == "ahl/s0/sim/state"
    assert keys.pid_torque("s0") == "ahl/s0/pid/torque"
    assert keys.pid_target("lab-2") == "ahl/lab-2/pid/target"
    assert keys.sim_teleport("s0") == "ahl/s0/sim/teleport"
    assert keys.sim_payload("s0") == "ahl/s0/sim/payload"
    assert keys.sim_wrench("s0") == "ahl/s0/sim/wrench"
    assert keys.sim_static_torque("s0") == "ahl/s0/sim/static_torque"
    assert keys.alive("s0", "pid") == "ahl/s0/alive/pid"
    assert keys.alive_all("sim") == "ahl/*/alive/sim"
    assert keys.sampler_of(keys.sim_state("b_7")) == "b_7"


@pytest.mark.parametrize("bad", ["", "a/b", "*", "s$0", "x" * 65, None, 3])
def test_bad_ids_rejected(bad):
    with pytest.raises(ValueError):
        keys.sim_state(bad)


def test_sampler_of_rejects_foreign_keys():
    with pytest.raises(ValueError):
        keys.sampler_of("other/s0/sim/state")
