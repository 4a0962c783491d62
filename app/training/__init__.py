"""Training and serving models: the knowledge base in, a stored version out, a predictor back."""

from app.training.models import (
    HYPERPARAMETER_NAMES,
    StoredPredictor,
    default_store_path,
    hyperparameters,
    load_predictor,
    train_model,
)

__all__ = [
    "HYPERPARAMETER_NAMES",
    "StoredPredictor",
    "default_store_path",
    "hyperparameters",
    "load_predictor",
    "train_model",
]
