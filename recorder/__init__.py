"""The recorder process: hears every robot's diagnostics and writes the run directory."""
