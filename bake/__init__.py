"""bake: simplify a dense mesh and bake its lost detail into normal and height maps."""

__version__ = "0.1.0"
