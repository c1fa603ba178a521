"""The package's version, apart from ``dtguided/__init__.py`` so that modules can read it
without importing the package's top level (which imports them back)."""

__version__ = "0.1.0"
