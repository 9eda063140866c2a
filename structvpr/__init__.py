"""structvpr: the command line, and what every stage shares (errors, configs, files).

The pipeline itself lives in the four stage packages: simworld -> recon -> learning -> eval.
"""

__version__ = "0.1.0"
