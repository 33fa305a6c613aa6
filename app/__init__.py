"""probeless-ar application layer: CLI, GL rendering, windows, files."""
