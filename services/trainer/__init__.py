"""Trainer service (issue 4): ELM training, cross-validation and the learning report."""
from services.trainer.core import (  # noqa: F401
    CVConfig, CVResult, CurveConfig, ELMConfig, GravityIdentification, cv_fast, cv_model_space, cv_reference,
    fit_elm, nominal_torque, train_fixed, train_input_extension, train_model_space, train_payload_predictor,
    training_curves,
)
