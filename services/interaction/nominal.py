"""The nominal analytic gravity compensation as the interaction service's equilibrium model.

An industrial controller's model: shared/ur5/dh.static_torque from the published DH table and masses
(and the declared payload), knowing nothing of unmodelled attachments. The model server only serves
ELM artifacts (shared.elm.ARTIFACT_KINDS), so this module runs the *unchanged* interaction service
(services/interaction/main.py, InteractionService) with this model plugged in locally instead of one
fetched from the server:

  python -m services.interaction.nominal --connect HUB --sampler-id s0 [--nominal-payload-kg 0] \
      [any interaction flag, e.g. --thresholds-nm 1,1,0.6,0.3,0.2,0.2]

Differences from the plain service: the model is never fetched (so no model server is needed and the
liveliness of one is not a hold reason); everything else (settling, stale-state hold, update rule,
clamps, status and stats) is the service's own code.
"""
import logging

import numpy as np
import zenoh

from services.interaction.core import InteractionConfig
from services.interaction.main import InteractionService, Models
from shared.service import parse, serve
from shared.ur5 import dh


class NominalModel:
    """Same interface as a fixed-payload artifact (kind "fixed"): predict_torque(q (N, 6)) -> (N, 6).

    The torque is dh.static_torque (DH table + published masses + declared payload). It is evaluated
    by MuJoCo's recursive Newton-Euler on a model built from the same table (shared/ur5/mjcf, no
    attachment; qvel = qacc = 0), ~20 us per posture instead of ~4 ms for the numpy regressor; the
    constructor checks both agree (1e-9 Nm) at a few postures."""
    kind = "fixed"

    def __init__(self, payload_kg: float = 0.0, payload_cog_m=dh.DEFAULT_PAYLOAD_COG_M):
        import mujoco
        from shared.ur5.mjcf import build_mjcf
        self.payload_kg = float(payload_kg)
        self.payload_cog_m = np.asarray(payload_cog_m, float)
        self.metadata = {"kind": "nominal", "model": {"payload_kg": self.payload_kg}}
        self._mj = mujoco
        self._m = mujoco.MjModel.from_xml_string(build_mjcf(1, payload_kg=self.payload_kg, payload_cog_m=self.payload_cog_m))
        self._d = mujoco.MjData(self._m)
        check = np.random.default_rng(0).uniform(-3, 3, (5, 6))
        err = np.abs(self._rne(check) - dh.static_torque(check, self.payload_kg, self.payload_cog_m)).max()
        if err > 1e-9:
            raise RuntimeError(f"MuJoCo nominal model disagrees with dh.static_torque by {err} Nm")

    def _rne(self, q) -> np.ndarray:
        out = np.empty_like(q)
        m, d = self._m, self._d
        for n in range(q.shape[0]):
            d.qpos[:] = q[n]
            d.qvel[:] = 0.0
            d.qacc[:] = 0.0
            self._mj.mj_inverse(m, d)
            out[n] = d.qfrc_inverse
        return out

    def predict_torque(self, q, payload_kg=None) -> np.ndarray:
        return self._rne(np.asarray(q, float).reshape(-1, 6))


class NominalInteractionService(InteractionService):
    def __init__(self, session, cfg, log, model: NominalModel):
        self._nominal = model
        super().__init__(session, cfg, log)
        self.fetch_models()

    def fetch_models(self) -> bool:
        m = Models()
        m.torque = self._nominal
        m.version = self.models.version + 1
        m.key = ("nominal",)
        self.models = m
        self.counters["model_loads"] += 1
        return True

    def _hold_reason(self, now: float):
        if self._settle_until is not None and now < self._settle_until:
            return "settling"
        return None


def run(conf: zenoh.Config, cfg: InteractionConfig, model: NominalModel, stop, log: logging.Logger) -> dict:
    stats = serve(conf, cfg, log, f"interaction (nominal analytic model, payload {model.payload_kg:.3g} kg)",
                  lambda session: NominalInteractionService(session, cfg, log, model), stop, nice=cfg.nice)
    stats["model"] = "nominal"
    return stats


def main(argv=None) -> None:
    args, cfg, conf, log, stop = parse(
        "ahl-interaction-nominal", __doc__.splitlines()[0], InteractionConfig, argv,
        extra=lambda p: p.add_argument("--nominal-payload-kg", type=float, default=0.0))
    # torque_model names it in the stats; model_timeout_s bounds the (pointless) wait for a model server in InteractionService.run.
    from dataclasses import replace
    cfg = replace(cfg, model_timeout_s=0.1, torque_model="nominal")
    run(conf, cfg, NominalModel(args.nominal_payload_kg), stop, log)


if __name__ == "__main__":
    main()
