"""structvpr: the top floor, the command line and the pipelines that chain the stages
(demo, benchmark, info).

Below it: the four stages simworld -> recon -> learning -> eval, and core at the bottom
(docs/architecture.md).
"""

__version__ = "0.1.0"
