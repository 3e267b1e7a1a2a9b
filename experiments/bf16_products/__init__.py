"""The experiment bf16_products (see its README.md)."""
