"""MAML and E-MAML as Stable-Baselines3 algorithms."""

from sb3_meta.maml.emaml import EMAML
from sb3_meta.maml.maml import MAML

__all__ = ["EMAML", "MAML"]
