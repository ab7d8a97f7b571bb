"""Play data: the domains' scripted collectors, Minari dataset I/O and the dataset card."""
