"""Environments: the kitchen factory and the skill-level wrapper."""
