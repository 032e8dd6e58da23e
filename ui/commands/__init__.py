"""One module per hairbooth subcommand group; each exposes ``register(subparsers)``."""
