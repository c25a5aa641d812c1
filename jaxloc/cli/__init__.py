"""The ``jaxloc`` command (see ``jaxloc.cli.main``)."""
