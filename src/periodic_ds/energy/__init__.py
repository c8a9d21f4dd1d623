"""Learned Lyapunov energies (paper section III.A, eqs. 1-7)."""

from ._flow import FlowEnergy, curve_loss
from ._flow_train import shape_targets, train_flow
from ._neum import NeumEnergy
from ._train import EnergyTrainingSet, energy_loss, train_energy
from ._warmup import warmup_training

__all__ = ["FlowEnergy", "curve_loss", "train_flow", "shape_targets", "NeumEnergy", "EnergyTrainingSet", "energy_loss",
           "train_energy", "warmup_training"]
