"""Objectives map a rollout to a number the optimiser maximises."""
