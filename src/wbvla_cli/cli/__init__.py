"""The `wbvla` command: one small typer module per subcommand, each a thin wrapper over the library."""
