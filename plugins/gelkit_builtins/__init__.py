"""gelkit's built-in plugins. They use only gelkit's public API and register through the
same entry points (pyproject.toml) a third-party package would use."""
