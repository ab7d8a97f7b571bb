"""Skill models and the Dirichlet-process prior over the skill latent space."""
