"""proppant_wf: proppant embedment in narrow fractures."""

__version__ = "0.1.0"
