"""Built-in representations, one module each, registered through the `repbench` entry points."""
