"""Simulation in Drake: plants, scenes, controllers as systems, episodes, Meshcat."""
