"""Command groups of the ``mvfm`` CLI, one module each (discovered by ``mvfm.cli``)."""
