"""Equilibrium models: the kinds, their uniform interface, and the artifact format.

Shared by the trainer (which builds them), the model server (which serves them) and the interaction
service (which evaluates them every tick). Every kind is a ``Model`` registered in ``KINDS``::

    kind                 predicts                                   parameterised by payload
    fixed                q -> tau at the payload it was trained with   no
    input_extension      (q, payload) -> tau  (Method I)               yes
    payload_predictor    (q, tau) -> payload  (the paper's predictor)  -
    model_space          (q, payload) -> tau  (Method II, generalist)  yes
    model_space_linear   tau = a(q) + p b(q)  (affine readout),         yes
                         and payload by inverting it in closed form
    nominal              the analytic static torque of the published    yes (the declared one when
                         UR5 parameters (no weights), and payload        none is given)
                         by inverting it
    inertial_affine      tau = a(q) + B(q) theta, theta = (m, m c)      yes: masses or (mass, CoG)
                         (model space over mass and CoG), payload       rows
                         estimation in closed form (shared.payload)
    input_extension_inertial  (q, m, m c) -> tau (Method I with CoG)    yes: masses or rows
    inertial_identification   LS-identified link parameters, payload    yes: masses or rows
                         through the rigid-body regressor
    friction_band        (q, payload) -> the friction band's          yes (the mass)
                         half-width per joint (predict_band; no
                         torque, no payload), learned per joint or
                         a constant where the band does not vary

Uniform interface::

    model.kind, model.metadata (the artifact's JSON), model.parameterised
    model.predict_torque(q (N,6) [rad], payload_kg (N,) | float | None) -> (N,6) [Nm]
        (the inertial kinds and nominal also take payload rows (N, 4) | (1, 4): mass kg, CoG xyz m)
    model.predict_payload(q (N,6) [rad], tau (N,6) [Nm]) -> (N,) [kg]
    model.robot              the robot description it was made for (shared.ur5.description) or None
    model.payload_range_kg   (min, max) of the payloads its training data held, or None
    model.profile_matters    False only for the nominal kind (it knows the arm, not the profile)

A call a model cannot answer raises ``ModelCallError`` (a ValueError): a fixed-payload model asked
about another payload, a parameterised one asked without a payload, a torque model asked for a
payload and the reverse.

Both payload inversions use ``least_squares_payload``: for a model affine in the payload mass,
tau_hat(p) = a(q) + p b(q), the payload that best explains a measured tau over the six joints is
p = b . (tau - a) / (b . b) (NaN where b = 0: the payload moves no joint).

Modules: ``base`` (the interface, the registry, the argument checks), the kinds by family
(``elm_kinds``: one ELM; ``band``: the friction band; ``specialist``: a specialist hidden layer with
a payload-dependent readout; ``nominal``; ``inertial``: affine in the payload's mass and CoG), and
``artifact`` (the files and bytes an artifact is, its provenance, what its signature covers).
Everything is imported from here: ``from shared.models import X``.
"""
# The kinds register in KINDS as their modules are imported, in this order.
from shared.models.base import (
    FIXED_PAYLOAD_TOL_KG, KINDS, PAYLOAD_SENSITIVITY_MIN, Model, ModelCallError, least_squares_payload,
    payload_array, payload_theta, q_array, recorded_torque_error_nm, register,
)
from shared.models.elm_kinds import FixedPayloadModel, InputExtensionModel, PayloadPredictorModel
from shared.models.band import FrictionBandModel
from shared.models.specialist import AffineModel, ModelSpaceModel
from shared.models.nominal import NominalModel
from shared.models.inertial import (
    InertialAffineModel, InertialIdentificationModel, InertialInputExtensionModel, inertial_terms,
)
from shared.models.artifact import (
    ARTIFACT_VERSION, SIGNATURE_FIELD, artifact_bytes, artifact_name, artifact_paths, load_artifact,
    load_artifact_bytes, provenance, save_artifact, signed_bytes, write_metadata,
)
from shared.payload import INERTIAL_TERM_KINDS

__all__ = [
    "ARTIFACT_VERSION", "FIXED_PAYLOAD_TOL_KG", "INERTIAL_TERM_KINDS", "KINDS", "PAYLOAD_SENSITIVITY_MIN",
    "SIGNATURE_FIELD", "AffineModel", "FixedPayloadModel", "FrictionBandModel", "InertialAffineModel",
    "InertialIdentificationModel", "InertialInputExtensionModel", "InputExtensionModel", "Model",
    "ModelCallError", "ModelSpaceModel", "NominalModel", "PayloadPredictorModel", "artifact_bytes",
    "artifact_name", "artifact_paths", "inertial_terms", "least_squares_payload", "load_artifact",
    "load_artifact_bytes", "payload_array", "payload_theta", "provenance", "q_array",
    "recorded_torque_error_nm", "register", "save_artifact", "signed_bytes", "write_metadata",
]
