"""Shared helpers: errors, atomic file writes, seeding."""
