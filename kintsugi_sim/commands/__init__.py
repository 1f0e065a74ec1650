"""Command groups of the ``kintsugi`` CLI, one module per group."""
