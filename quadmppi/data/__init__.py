"""The bootstrap dataset: generation by PID flights, schema, storage and validation."""
