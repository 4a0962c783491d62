"""Training and serving models: the knowledge base in, a stored version out, a predictor back."""

from app.training.models import (
    StoredPredictor,
    default_store_path,
    load_predictor,
    train_model,
)

__all__ = ["StoredPredictor", "default_store_path", "load_predictor", "train_model"]
