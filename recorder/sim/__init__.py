"""The bundled simulator: full and reduced plant models, controllers, one numba kernel."""

from __future__ import annotations

from recorder.sim._layout import ControllerKind, DelayModel
from recorder.sim.params import DELAY_MODELS, PlantParams
from recorder.sim.source import SimSource, simulate

__all__ = ["DELAY_MODELS", "ControllerKind", "DelayModel", "PlantParams", "SimSource", "simulate"]
