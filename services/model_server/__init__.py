"""Model server: artifacts from a directory, predictions over a Zenoh queryable, weights for local use."""
from services.model_server.core import ModelServerConfig, ModelStore, RequestError, answer_predict  # noqa: F401
