"""Hand-guiding experiments: `python -m lab.handling --help`."""
