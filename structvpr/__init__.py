"""structvpr: the top floor, the command line (cli, commands/) and the pipelines that chain the
stages (pipeline, used by demo and benchmark/).

Below it: the four stages simworld -> recon -> learning -> eval, and core at the bottom
(docs/architecture.md).
"""

__version__ = "0.1.0"
