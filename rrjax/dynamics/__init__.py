"""The virtual RoboRacer: single-track models, tyres, actuators, sensors, presets."""

from rrjax.dynamics.plant import Command, Estimate, PlantState, init, observe, rollout, step
from rrjax.dynamics.presets import preset
from rrjax.dynamics.vehicle import VehicleConfig, VehicleParams, magic_formula, make_params

__all__ = ["Command", "Estimate", "PlantState", "init", "step", "observe", "rollout", "preset",
           "VehicleConfig", "VehicleParams", "make_params", "magic_formula"]
