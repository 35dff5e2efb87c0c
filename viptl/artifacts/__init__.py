"""The artefact chain: cache keys of every artefact, the builders, and the locked on-disk store."""
