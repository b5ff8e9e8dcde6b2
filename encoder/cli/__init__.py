"""Command-line tools (``pwt-info``, ``pwt-convert``, ``pwt-demo``, ...)."""
