"""The ``swarmloc`` command: dispatches to the subcommands each package owns."""
