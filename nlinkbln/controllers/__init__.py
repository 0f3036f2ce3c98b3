"""The controllers: model-based BLF, state- and output-feedback RBF-BLF, PD + gravity."""

from .base import Controller, GainWarning
from .model_based import ModelBased, PDGravity
from .rbf_blf import OutputFeedback, StateFeedback

__all__ = ["Controller", "GainWarning", "ModelBased", "OutputFeedback", "PDGravity", "StateFeedback"]

#: CLI names -> classes
CONTROLLERS = {
    "model-based": ModelBased,
    "state-feedback": StateFeedback,
    "output-feedback": OutputFeedback,
    "pd": PDGravity,
}
