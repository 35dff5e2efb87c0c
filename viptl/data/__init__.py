"""Videos the method learns from: the human demonstration and the play data."""
