"""Scene-flow labels from tracklets (`dft flow`), their check (`dft flow-check`), the pair loading API."""
