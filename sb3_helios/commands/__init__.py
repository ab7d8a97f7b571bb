"""Sub-commands of ``helios-sb3``: argument parsing, then one library call each."""
