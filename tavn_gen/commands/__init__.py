"""One module per ``tavn-gen`` subcommand: ``add_arguments(parser)`` and ``run(args)``."""
