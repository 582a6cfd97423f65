"""wbvla: a reference implementation of WholeBodyVLA (arXiv 2512.11047).

Each pipeline stage is a library module; the `wbvla` command (``wbvla_cli.cli``) wraps them.
"""

__version__ = "0.1.0"
