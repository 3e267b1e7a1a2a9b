"""The experiment realistic_family_oracle (see its README.md)."""
