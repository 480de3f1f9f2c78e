"""Interoperability with other control toolkits (optional dependencies, imported lazily)."""
