"""The `bake` command line."""
