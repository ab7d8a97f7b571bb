"""Environments: the domains' factories, the generic observation view and success info, and the skill-level wrapper."""
