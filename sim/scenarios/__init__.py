"""The scenario catalogue: the registry and the built-in scenarios, and scenario files (TOML)."""
