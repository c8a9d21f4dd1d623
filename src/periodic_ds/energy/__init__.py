"""Learned Lyapunov energies (paper section III.A, eqs. 1-7)."""

from ._neum import NeumEnergy
from ._train import EnergyTrainingSet, energy_loss, train_energy

__all__ = ["NeumEnergy", "EnergyTrainingSet", "energy_loss", "train_energy"]
