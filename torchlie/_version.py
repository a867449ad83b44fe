# The package version, read by pyproject.toml ([tool.setuptools.dynamic]) without importing torch.
__version__ = "0.1.0"
